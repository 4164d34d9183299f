"""Low-level, fault-tolerant walk over an MCAP file (used by the reader and recover).

The walk reads the top-level records one by one and stops cleanly at the
first incomplete one, so a file cut at any byte yields every complete chunk
before the cut. Record bodies are parsed with the mcap library's record
classes. Inside a chunk, message positions come from the chunk's MessageIndex
records (read with numpy: the fast path) when they are all present; otherwise
the chunk's records are walked one by one.
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Metadata, Schema

from bench.errors import RecordingError

MAGIC = b"\x89MCAP0\r\n"
_REC = struct.Struct("<BQ")
_U16 = struct.Struct("<H")
_CHUNK_TIMES = struct.Struct("<QQ")
_INDEX_HEAD = struct.Struct("<HI")


@dataclass
class ChunkMessages:
    """The messages of one chunk (or of the loose top-level messages): buffer + positions."""

    buffer: npt.NDArray[np.uint8]  # the chunk's records, plus 64 zero bytes of padding
    offsets: npt.NDArray[np.int64]  # record start of each message, in record order
    channels: npt.NDArray[np.int64]  # channel id of each message
    start_ns: int
    end_ns: int
    raw: bytes = b""  # the chunk's records, uncompressed (for recover)


@dataclass
class ScanResult:
    path: Path
    file_size: int
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkMessages] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    data_end: bool = False
    complete: bool = False
    good_bytes: int = 0  # bytes up to the end of the last complete record
    lost_span_ns: tuple[int, int] | None = None  # times of a chunk cut by the truncation
    cut_record: str | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def missing_bytes(self) -> int:
        return self.file_size - self.good_bytes


def _stream(body: bytes | memoryview) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(bytes(body)))


def scan(path: str | Path) -> ScanResult:
    """Walk ``path``; raise :class:`RecordingError` if it is not an MCAP file at all."""
    target = Path(path)
    try:
        data = target.read_bytes()
    except FileNotFoundError:
        raise RecordingError(f"recording not found: {target}") from None
    except IsADirectoryError:
        raise RecordingError(f"expected an MCAP file, but got a directory: {target}") from None
    except OSError as exc:
        raise RecordingError(f"cannot read recording {target}: {exc.strerror}") from None
    size = len(data)
    if size == 0:
        raise RecordingError(f"expected an MCAP recording, but {target} is empty")
    if data[: len(MAGIC)] != MAGIC[: min(size, len(MAGIC))]:
        raise RecordingError(
            f"expected an MCAP recording (magic {MAGIC!r}), but {target} starts with "
            f"{data[:8]!r}")
    if size <= len(MAGIC):
        raise RecordingError(
            f"recording {target} is truncated: only {size} bytes, no record is complete")
    result = ScanResult(path=target, file_size=size, good_bytes=len(MAGIC))
    loose = bytearray()
    loose_offsets: list[int] = []
    loose_channels: list[int] = []
    view = memoryview(data)
    pos = len(MAGIC)
    pending: list[Any] = []  # [chunk, index bodies...] until the next other record
    while True:
        if pos + _REC.size > size:
            if pos < size:
                result.cut_record = "record header"
            break
        opcode, length = _REC.unpack_from(data, pos)
        end = pos + _REC.size + length
        if end > size:
            result.cut_record = _opcode_name(opcode)
            if opcode == Opcode.CHUNK and size - pos - _REC.size >= _CHUNK_TIMES.size:
                result.lost_span_ns = _CHUNK_TIMES.unpack_from(data, pos + _REC.size)
            break
        body = view[pos + _REC.size: end]
        if pending and opcode != Opcode.MESSAGE_INDEX:
            _add_chunk(result, pending[0], pending[1:])
            pending = []
        try:
            footer_done = _handle(result, opcode, body, loose, loose_offsets, loose_channels,
                                  view[pos:end], pending)
        except Exception as exc:  # a corrupt record body: keep what was read so far
            result.warnings.append(
                f"corrupt {_opcode_name(opcode)} record at byte {pos}: {exc}; reading stops there")
            break
        pos = end
        result.good_bytes = pos
        if footer_done:
            if data[pos: pos + len(MAGIC)] == MAGIC:
                result.good_bytes = pos + len(MAGIC)
                result.complete = True
            else:
                result.cut_record = "closing magic"
            break
    if pending:
        _add_chunk(result, pending[0], pending[1:])
    if loose_offsets:
        result.chunks.append(_loose_chunk(bytes(loose), loose_offsets, loose_channels))
    return result


def _handle(result: ScanResult, opcode: int, body: memoryview, loose: bytearray,
            loose_offsets: list[int], loose_channels: list[int], record: memoryview,
            pending: list[Any]) -> bool:
    if opcode == Opcode.CHUNK:
        if not result.data_end:
            pending.append(Chunk.read(_stream(body)))
    elif opcode == Opcode.MESSAGE_INDEX:
        if pending:
            pending.append(bytes(body))
    elif opcode == Opcode.SCHEMA:
        schema = Schema.read(_stream(body))
        result.schemas.setdefault(schema.id, schema)
    elif opcode == Opcode.CHANNEL:
        channel = Channel.read(_stream(body))
        result.channels.setdefault(channel.id, channel)
    elif opcode == Opcode.MESSAGE:
        if not result.data_end:
            loose_offsets.append(len(loose))
            loose_channels.append(_U16.unpack_from(body, 0)[0])
            loose.extend(record)
    elif opcode == Opcode.METADATA:
        if not result.data_end:
            result.metadata.append(Metadata.read(_stream(body)))
    elif opcode == Opcode.ATTACHMENT:
        if not result.data_end:
            result.attachments.append(Attachment.read(_stream(body)))
    elif opcode == Opcode.DATA_END:
        result.data_end = True
    elif opcode == Opcode.FOOTER:
        return True
    return False


def _add_chunk(result: ScanResult, chunk: Chunk, indexes: list[bytes]) -> None:
    where = f"chunk at +{_rel(result, chunk.message_start_time)}"
    if chunk.compression == "zstd":
        try:
            raw = zstandard.ZstdDecompressor().decompress(
                chunk.data, max_output_size=max(chunk.uncompressed_size, 1))
        except zstandard.ZstdError as exc:
            result.warnings.append(f"skipped {where}: cannot decompress ({exc})")
            return
    elif chunk.compression == "":
        raw = bytes(chunk.data)
    else:
        result.warnings.append(f"skipped {where}: unsupported compression {chunk.compression!r}")
        return
    if chunk.uncompressed_crc != 0 and zlib.crc32(raw) != chunk.uncompressed_crc:
        result.warnings.append(f"skipped {where}: CRC mismatch (corrupt data)")
        return
    buffer = np.frombuffer(raw + bytes(64), dtype=np.uint8)
    found = _from_indexes(result, raw, buffer, indexes) if indexes else None
    offsets, channels = found if found is not None else _walk_chunk(result, raw, 0, len(raw))
    result.chunks.append(ChunkMessages(buffer=buffer, offsets=offsets, channels=channels,
                                       start_ns=chunk.message_start_time,
                                       end_ns=chunk.message_end_time, raw=raw))


def _from_indexes(result: ScanResult, raw: bytes, buffer: npt.NDArray[np.uint8],
                  indexes: list[bytes]) -> tuple[npt.NDArray[np.int64],
                                                 npt.NDArray[np.int64]] | None:
    """Message positions from the chunk's MessageIndex records; None if they do not fit.

    The stretches between indexed messages (channel and schema records, and any
    message an incomplete index missed) are walked record by record.
    """
    off_parts, ch_parts = [], []
    for body in indexes:
        if len(body) < 6:
            return None
        channel_id, records_len = _INDEX_HEAD.unpack_from(body, 0)
        if records_len % 16 or 6 + records_len > len(body):
            return None
        pairs = np.frombuffer(body, dtype="<u8", count=records_len // 8, offset=6)
        if pairs.size == 0:
            continue
        off_parts.append(pairs[1::2].astype(np.int64))
        ch_parts.append(np.full(pairs.size // 2, channel_id, dtype=np.int64))
    if not off_parts:
        return None
    offsets = np.concatenate(off_parts)
    channels = np.concatenate(ch_parts)
    if len(off_parts) > 1:
        order = np.argsort(offsets, kind="stable")
        offsets, channels = offsets[order], channels[order]
    size = len(raw)
    if offsets[0] < 0 or offsets[-1] + 9 > size or np.any(offsets[1:] <= offsets[:-1]):
        return None
    if not np.all(buffer[offsets] == int(Opcode.MESSAGE)):
        return None
    if np.any(gather_u32(buffer, offsets + 5) != 0):
        return None  # a record longer than 4 GiB: not from an index that fits this chunk
    ends = offsets + 9 + gather_u32(buffer, offsets + 1).astype(np.int64)
    if ends[-1] > size or np.any(ends[:-1] > offsets[1:]):
        return None
    gap_starts = np.concatenate(([0], ends))
    gap_stops = np.concatenate((offsets, [size]))
    gaps = np.flatnonzero(gap_stops > gap_starts)
    extra_off: list[npt.NDArray[np.int64]] = [offsets]
    extra_ch: list[npt.NDArray[np.int64]] = [channels]
    for a, b in zip(gap_starts[gaps].tolist(), gap_stops[gaps].tolist(), strict=True):
        if b > a:
            o, c = _walk_chunk(result, raw, a, b)
            extra_off.append(o)
            extra_ch.append(c)
    if len(extra_off) > 1:
        offsets = np.concatenate(extra_off)
        channels = np.concatenate(extra_ch)
        order = np.argsort(offsets, kind="stable")
        offsets, channels = offsets[order], channels[order]
    return offsets, channels


def _walk_chunk(result: ScanResult, raw: bytes, pos: int, size: int
                ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Positions and channels of the messages in ``raw[pos:size]``, record by record."""
    offsets: list[int] = []
    channels: list[int] = []
    unpack = _REC.unpack_from
    message = int(Opcode.MESSAGE)
    while pos + _REC.size <= size:
        opcode, length = unpack(raw, pos)
        end = pos + _REC.size + length
        if end > size:
            result.warnings.append("a chunk ends inside a record; its tail is ignored")
            break
        if opcode == message:
            offsets.append(pos)
            channels.append(raw[pos + 9] | (raw[pos + 10] << 8))
        elif opcode == Opcode.SCHEMA:
            schema = Schema.read(_stream(raw[pos + 9: end]))
            result.schemas.setdefault(schema.id, schema)
        elif opcode == Opcode.CHANNEL:
            channel = Channel.read(_stream(raw[pos + 9: end]))
            result.channels.setdefault(channel.id, channel)
        pos = end
    return np.asarray(offsets, dtype=np.int64), np.asarray(channels, dtype=np.int64)


def _loose_chunk(raw: bytes, offsets: list[int], channels: list[int]) -> ChunkMessages:
    buffer = np.frombuffer(raw + bytes(64), dtype=np.uint8)
    off = np.asarray(offsets, dtype=np.int64)
    logs = gather_u64(buffer, off + 15)
    return ChunkMessages(buffer=buffer, offsets=off, channels=np.asarray(channels, np.int64),
                         start_ns=int(logs.min()), end_ns=int(logs.max()), raw=raw)


def gather_u64(buffer: npt.NDArray[np.uint8], at: npt.NDArray[np.int64]) -> npt.NDArray[Any]:
    """Little-endian u64 at each position of ``at`` (one 1-D gather per byte: fastest)."""
    out = buffer[at].astype(np.uint64)
    for k in range(1, 8):
        out |= buffer[at + k].astype(np.uint64) << np.uint64(8 * k)
    return out


def gather_u32(buffer: npt.NDArray[np.uint8], at: npt.NDArray[np.int64]) -> npt.NDArray[Any]:
    out = buffer[at].astype(np.uint32)
    for k in range(1, 4):
        out |= buffer[at + k].astype(np.uint32) << np.uint32(8 * k)
    return out


def _rel(result: ScanResult, t_ns: int) -> str:
    first = result.chunks[0].start_ns if result.chunks else t_ns
    return f"{(t_ns - first) / 1e9:.3f} s"


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"record (opcode 0x{opcode:02x})"


def describe_truncation(result: ScanResult) -> str | None:
    """A one-line warning saying how much of a truncated/unfinished file is missing."""
    if result.complete:
        return None
    first = min((c.start_ns for c in result.chunks), default=None)
    last = max((c.end_ns for c in result.chunks), default=None)
    if last is not None and first is not None:
        ends = f"readable data ends at +{(last - first) / 1e9:.3f} s"
    else:
        ends = "no message is readable"
    if result.data_end:
        return (f"recording {result.path.name} has all its data but an incomplete summary "
                f"({result.missing_bytes} bytes cut from the index); {ends}; "
                f"`bench recover` rewrites it")
    parts = [f"recording {result.path.name} is truncated or was not finished"]
    if result.cut_record is not None and result.missing_bytes:
        parts.append(f"the last {result.missing_bytes} bytes are an incomplete "
                     f"{result.cut_record}")
    if result.lost_span_ns is not None and first is not None:
        a, b = result.lost_span_ns
        parts.append(f"the cut chunk held {(b - a) / 1e9:.3f} s of messages "
                     f"(+{(a - first) / 1e9:.3f} to +{(b - first) / 1e9:.3f} s)")
    else:
        parts.append("messages after its last complete chunk (at most one chunk interval, "
                     "about 1 s) are missing")
    parts.append(ends)
    return "; ".join(parts)
