"""Exports of a recording: decoded signals to CSV, raw frames to BLF / ASC."""

from __future__ import annotations

import csv
from pathlib import Path

import can

from bench.errors import RecordingError
from bench.recording.reader import Recording

_FRAME_WRITERS = {"blf": can.BLFWriter, "asc": can.ASCWriter}


def export_csv(path: Path, directory: Path) -> list[Path]:
    """One ``<Message>.csv`` per message with samples: drive_time_us, log_time_ns, signals."""
    written: list[Path] = []
    with Recording.open(path) as rec:
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecordingError(f"cannot create {directory}: {exc.strerror}") from None
        for name in rec.codec.message_names:
            arrays = rec.signals(name)
            if not len(arrays):
                continue
            target = directory / f"{name}.csv"
            columns = [arrays.drive_time_us, arrays.log_time_ns,
                       *(arrays.values[s] for s in arrays.names)]
            with open(target, "w", newline="") as handle:
                out = csv.writer(handle)
                out.writerow(["drive_time_us", "log_time_ns", *arrays.names])
                cols = [c.tolist() for c in columns]
                out.writerows(zip(*cols, strict=True))
            written.append(target)
    return written


def export_frames(path: Path, target: Path, fmt: str) -> int:
    """Write every raw frame with python-can's own BLF or ASC writer; returns the count."""
    try:
        writer_type = _FRAME_WRITERS[fmt]
    except KeyError:
        raise RecordingError(f"expected a frame format {sorted(_FRAME_WRITERS)}, "
                             f"but got {fmt!r}") from None
    with Recording.open(path) as rec:
        try:
            writer = writer_type(str(target))
        except OSError as exc:
            raise RecordingError(f"cannot create {target}: {exc.strerror}") from None
        count = 0
        try:
            for msg in rec.frames():
                writer.on_message_received(msg)
                count += 1
        finally:
            writer.stop()
    return count


__all__ = ["export_csv", "export_frames"]
