"""What a walk over an MCAP file found (:func:`bench.recording.scan.scan`).

Its own module so that the summary check (:mod:`bench.recording.summary_check`),
which the walk calls, reads the same record without importing the walk.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
from mcap.records import Attachment, Channel, Metadata, Schema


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
    # damage found while reading (a score of this file is ERROR with these reasons)
    integrity_problems: list[str] = field(default_factory=list)
    damaged_attachments: list[str] = field(default_factory=list)  # names, not used
    records: list[tuple[int, int, int]] = field(default_factory=list)  # (opcode, start, end)
    data_end_at: int | None = None  # where the DataEnd record starts
    footer_at: int | None = None  # where the Footer record starts
    inflated_bytes: int = 0  # uncompressed bytes of every chunk so far

    @property
    def missing_bytes(self) -> int:
        return self.file_size - self.good_bytes


__all__ = ["ChunkMessages", "ScanResult"]
