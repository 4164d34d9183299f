"""Damage for recordings: find MCAP records in a file's bytes and change them.

Not a test module; imported by tests/reliability/test_rel_integrity.py and
test_rel_hostile.py. Everything works on bytes (a copy of a real recording), by
the MCAP layout (magic, then records of opcode u8 + length u64 + body), so a test
can change exactly one field and say which.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

MAGIC_SIZE = 8
HEAD = 9  # opcode u8 + length u64
CHUNK = 0x06
MESSAGE_INDEX = 0x07
ATTACHMENT = 0x09
METADATA = 0x0C
DATA_END = 0x0F
FOOTER = 0x02


@dataclass(frozen=True)
class Record:
    opcode: int
    start: int  # of the record (its opcode byte)
    end: int  # just past it

    @property
    def body(self) -> int:
        return self.start + HEAD


def records(blob: bytes) -> Iterator[Record]:
    """The top-level records of ``blob`` (stops at the first incomplete one)."""
    pos = MAGIC_SIZE
    while pos + HEAD <= len(blob):
        opcode, length = struct.unpack_from("<BQ", blob, pos)
        end = pos + HEAD + length
        if end > len(blob):
            return
        yield Record(opcode, pos, end)
        pos = end


def of_kind(blob: bytes, opcode: int) -> list[Record]:
    return [r for r in records(blob) if r.opcode == opcode]


def attachment(blob: bytes, name: str) -> Record:
    for r in of_kind(blob, ATTACHMENT):
        length = struct.unpack_from("<I", blob, r.body + 16)[0]
        if blob[r.body + 20: r.body + 20 + length].decode() == name:
            return r
    raise KeyError(name)


def metadata_record(blob: bytes, name: str) -> Record:
    for r in of_kind(blob, METADATA):
        length = struct.unpack_from("<I", blob, r.body)[0]
        if blob[r.body + 4: r.body + 4 + length].decode() == name:
            return r
    raise KeyError(name)


def replace_in(blob: bytes, record: Record, old: bytes, new: bytes) -> bytes:
    """``old`` replaced by ``new`` (same length) once inside ``record``."""
    assert len(old) == len(new)
    at = blob.index(old, record.start, record.end)
    return blob[:at] + new + blob[at + len(old):]


def flip_bit(blob: bytes, position: int, bit: int = 0) -> bytes:
    out = bytearray(blob)
    out[position] ^= 1 << bit
    return bytes(out)


def refresh_attachment_crc(blob: bytes, record: Record) -> bytes:
    """The attachment's CRC recomputed (as a careless rewrite would)."""
    out = bytearray(blob)
    crc = zlib.crc32(out[record.body: record.end - 4])
    out[record.end - 4: record.end] = struct.pack("<I", crc)
    return bytes(out)


def without_data_crc(blob: bytes) -> bytes:
    """DataEnd's data-section CRC set to 0 (not computed, as in older recordings); the
    summary CRC still covers only the summary, so the file stays otherwise valid."""
    (data_end,) = of_kind(blob, DATA_END)
    out = bytearray(blob)
    out[data_end.body: data_end.body + 4] = bytes(4)
    return bytes(out)


def set_chunk_uncompressed_size(blob: bytes, size: int) -> bytes:
    chunk = of_kind(blob, CHUNK)[0]
    out = bytearray(blob)
    out[chunk.body + 16: chunk.body + 24] = struct.pack("<Q", size)
    return bytes(out)


def replace_chunk_data(blob: bytes, data: bytes, declared_size: int, crc: int = 0) -> bytes:
    """The first chunk with ``data`` (zstd) in place of its own, declaring ``declared_size``
    uncompressed bytes (the records after it keep their order; offsets shift)."""
    chunk = of_kind(blob, CHUNK)[0]
    start_end = blob[chunk.body: chunk.body + 16]
    body = (start_end + struct.pack("<QI", declared_size, crc) + struct.pack("<I", 4) + b"zstd"
            + struct.pack("<Q", len(data)) + data)
    record = struct.pack("<BQ", CHUNK, len(body)) + body
    return blob[: chunk.start] + record + blob[chunk.end:]
