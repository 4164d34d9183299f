"""The records of one MCAP chunk, decompressed with a bounded output size.

A chunk declares its uncompressed size; nothing larger than
:data:`MAX_CHUNK_BYTES_READ` is ever allocated, and a chunk whose data do not
decompress to exactly the size it declares is damaged (:class:`DamagedChunk`).
Compressions: ``zstd`` (what the recorder writes), ``lz4`` (the other standard
MCAP compression, e.g. a recording rewritten with the mcap library) and none.
"""

from __future__ import annotations

from typing import Any

import lz4.frame  # type: ignore[import-untyped]
import zstandard
from mcap.records import Chunk

from bench.errors import RecordingError

# The recorder closes a chunk once it passes 16 MiB (bench/recording/mcap_sink.py
# MAX_CHUNK_BYTES; chunks normally close by time, well before): four times that is
# the most one chunk of a recording may declare.
MAX_CHUNK_BYTES_READ = 64 * 1024 * 1024
COMPRESSIONS = ("zstd", "lz4", "")


class DamagedChunk(ValueError):
    """The chunk's data cannot be what its header declares (the reason is the message)."""


def inflate(chunk: Chunk, *, where: str) -> bytes:
    """The uncompressed records of ``chunk``.

    Raises RecordingError (bad input, refused) if the chunk declares more than
    :data:`MAX_CHUNK_BYTES_READ`, DamagedChunk if it cannot be decompressed, uses an
    unknown compression or holds another size than it declares.
    """
    declared = chunk.uncompressed_size
    if declared > MAX_CHUNK_BYTES_READ:
        raise RecordingError(
            f"{where}: expected a chunk of at most {MAX_CHUNK_BYTES_READ >> 20} MiB "
            f"uncompressed, but it declares {declared} bytes")
    limit = declared + 1  # one byte more than declared shows a chunk that holds more
    try:
        if chunk.compression == "zstd":
            reader = zstandard.ZstdDecompressor().stream_reader(chunk.data,
                                                                read_across_frames=True)
            raw = _read_bounded(reader, limit)
        elif chunk.compression == "lz4":
            inflater = lz4.frame.LZ4FrameDecompressor()
            raw = inflater.decompress(chunk.data, max_length=limit)
            if len(raw) == declared and not inflater.eof:
                raise DamagedChunk(f"expected its lz4 frame to end after the {declared} "
                                   f"bytes it declares, but it does not")
        elif chunk.compression == "":
            raw = bytes(chunk.data)
        else:
            raise DamagedChunk(f"expected compression zstd, lz4 or none, but got "
                               f"{chunk.compression!r}")
    except (zstandard.ZstdError, RuntimeError, OSError) as exc:
        raise DamagedChunk(f"cannot decompress ({exc})") from None
    if len(raw) != declared:
        got = f"more than {declared}" if len(raw) > declared else str(len(raw))
        raise DamagedChunk(f"expected {declared} bytes uncompressed (as it declares), but it "
                           f"holds {got}")
    return raw


def _read_bounded(reader: Any, limit: int) -> bytes:
    parts: list[bytes] = []
    total = 0
    while total < limit:
        part = reader.read(limit - total)
        if not part:
            break
        parts.append(part)
        total += len(part)
    return b"".join(parts)
