"""Read a recording back: metadata, attachments, events, frames and signal arrays.

Signals are decoded from the raw channel with the recording's own attached
DBC (vectorised, :meth:`drivers.codec.Codec.decode_rows`); only E2E-valid
frames (CRC good, counter in order or after a loss) are returned. The file is
never modified. A truncated or unfinished file is read up to its last complete
chunk, with a warning in :attr:`Recording.warnings` saying what is missing.

Damage is never read past silently: :attr:`Recording.integrity_problems` lists
what the scan found (a chunk or attachment failing its CRC, sizes or a summary
that disagree with the data, bytes after the end) and what the metadata checks
found (the recorded spec hash and virtual-actuator parameter hash against what
was attached, :mod:`bench.recording.integrity`). Damaged chunks and attachments
are not used; scoring a recording with any problem gives ERROR with them as the
reason (:func:`procedures.scoring.score_recording`).
"""

from __future__ import annotations

import json
import warnings as _warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import can
import numpy as np
import numpy.typing as npt

from bench.errors import RecordingError
from bench.recording import schemas
from bench.recording.events import Event
from bench.recording.frame_check import (
    CHECK_CODE,
    USABLE_CODES,
    classify_recorded,
    command_limits_of,
)
from bench.recording.integrity import metadata_problems
from bench.recording.raw_frames import RawFrames, extract_raw_frames
from bench.recording.scan import describe_truncation, scan
from bench.recording.scan_result import ScanResult
from drivers.codec import DRIVE_TIME_SIGNAL, E2E_SIGNALS, Codec, load_database_string
from drivers.drive_time import place_low_bits, unwrap
from drivers.e2e import ClassifiedFrames, FrameCheck, FrameStats
from drivers.errors import ProtocolError
from drivers.limits import CommandLimits

NO_DRIVE_TIME = -1  # drive_time_us of samples before/without any full drive time


@dataclass(frozen=True)
class SignalArrays:
    """The E2E-valid samples of one message: times and one array per payload signal.

    ``drive_time_us`` is the frame's own drive time on the full timeline; for
    messages without one (commands, status acks) it is the latest full drive
    time received before the frame. Signals of other multiplexer pages are NaN.
    """

    message: str
    drive_time_us: npt.NDArray[np.int64]
    log_time_ns: npt.NDArray[np.int64]
    values: Mapping[str, npt.NDArray[Any]]

    def __len__(self) -> int:
        return int(self.drive_time_us.shape[0])

    def __getitem__(self, signal: str) -> npt.NDArray[Any]:
        try:
            return self.values[signal]
        except KeyError:
            raise RecordingError(
                f"expected a signal of {self.message} ({', '.join(self.values)}), "
                f"but got {signal!r}") from None

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.values)


@dataclass(frozen=True)
class ChannelSummary:
    topic: str
    message_encoding: str
    schema_name: str
    message_count: int
    rate_hz: float


class Recording:
    """A recording opened for reading; use :meth:`open`."""

    def __init__(self, result: ScanResult) -> None:
        self._scan = result
        self.path = result.path
        self.warnings: list[str] = list(result.warnings)
        note = describe_truncation(result)
        if note is not None:
            self.warnings.append(note)
        self.truncated = not result.complete
        self.metadata: dict[str, dict[str, str]] = {}
        for record in result.metadata:
            name = record.name
            n = 2
            while name in self.metadata:
                name = f"{record.name}#{n}"
                n += 1
            self.metadata[name] = dict(record.metadata)
        self.attachments: dict[str, bytes] = {a.name: bytes(a.data) for a in result.attachments}
        self.integrity_problems: tuple[str, ...] = self._check_integrity()
        self.codec = self._load_codec()
        self._topics = {cid: ch.topic for cid, ch in result.channels.items()}
        self._check_channels()

    @classmethod
    def open(cls, path: str | Path) -> Recording:
        return cls(scan(path))

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._scan.chunks.clear()

    # -- summary -------------------------------------------------------------
    @cached_property
    def _message_counts(self) -> dict[int, int]:
        counts: dict[int, int] = {}
        for chunk in self._scan.chunks:
            ids, n = np.unique(chunk.channels, return_counts=True)
            for cid, k in zip(ids.tolist(), n.tolist(), strict=True):
                counts[cid] = counts.get(cid, 0) + k
        return counts

    @property
    def start_ns(self) -> int | None:
        return min((c.start_ns for c in self._scan.chunks), default=None)

    @property
    def end_ns(self) -> int | None:
        return max((c.end_ns for c in self._scan.chunks), default=None)

    @property
    def duration_s(self) -> float:
        start, end = self.start_ns, self.end_ns
        return 0.0 if start is None or end is None else (end - start) / 1e9

    @property
    def channels(self) -> list[ChannelSummary]:
        duration = self.duration_s
        out = []
        for cid, ch in sorted(self._scan.channels.items()):
            count = self._message_counts.get(cid, 0)
            schema = self._scan.schemas.get(ch.schema_id)
            out.append(ChannelSummary(
                topic=ch.topic, message_encoding=ch.message_encoding,
                schema_name=schema.name if schema is not None else "",
                message_count=count, rate_hz=count / duration if duration > 0 else 0.0))
        return out

    # -- events ----------------------------------------------------------------
    @cached_property
    def _events(self) -> list[Event]:
        ids = [cid for cid, t in self._topics.items() if t == schemas.EVENTS_TOPIC]
        out: list[Event] = []
        for chunk in self._scan.chunks:
            for cid in ids:
                for off in chunk.offsets[chunk.channels == cid].tolist():
                    out.append(_parse_event(chunk.raw, off, self.warnings))
        out.sort(key=lambda e: e.log_time_ns)
        return out

    def events(self, kind: str | None = None) -> list[Event]:
        return [e for e in self._events if kind is None or e.kind == kind]

    # -- raw frames --------------------------------------------------------------
    @cached_property
    def _raw(self) -> RawFrames:
        ids = {cid for cid, ch in self._scan.channels.items()
               if ch.topic == schemas.RAW_TOPIC and ch.message_encoding == schemas.RAW_ENCODING}
        return extract_raw_frames(self._scan.chunks, ids)

    @cached_property
    def _checks(self) -> tuple[npt.NDArray[np.int8], npt.NDArray[np.int64],
                               dict[str, FrameStats], npt.NDArray[np.int64]]:
        """Per frame: outcome code, lost before it, the stats, implausibility reason."""
        raw = self._raw
        skip = raw.is_error | raw.is_remote
        return classify_recorded(self.codec, raw.ids, raw.is_extended, raw.is_rx, skip,
                                 raw.lengths, raw.rows, raw.long_data, self.command_limits)

    @cached_property
    def command_limits(self) -> CommandLimits:
        """The command limits the run was made with (``run`` metadata; else the nominal
        ones): they bound what the drive's frames may plausibly carry."""
        try:
            return command_limits_of(self.metadata.get(schemas.METADATA_RUN, {}))
        except ValueError as exc:
            self.warnings.append(f"unreadable command limits in the run metadata: {exc}; "
                                 "plausibility checked with the nominal ones")
            return CommandLimits()

    @cached_property
    def frame_checks(self) -> ClassifiedFrames:
        """The E2E outcome of every raw frame (both directions, recording order): what
        :attr:`frame_stats` counts and :meth:`signals` keeps only the usable ones of."""
        raw = self._raw
        codes, lost, _, reasons = self._checks
        return ClassifiedFrames(frame_id=raw.ids, is_rx=raw.is_rx, code=codes,
                                lost_before=lost, log_time_ns=raw.log_time_ns,
                                implausible_reason=reasons)

    @cached_property
    def _usable(self) -> npt.NDArray[np.bool_]:
        return np.isin(self._checks[0], USABLE_CODES) & ~self._raw.is_extended

    @property
    def frame_stats(self) -> dict[str, FrameStats]:
        """E2E counts recomputed from the raw frames: ``{"rx": ..., "tx": ...}``."""
        return self._checks[2]

    @property
    def frame_count(self) -> int:
        return len(self._raw)

    @property
    def error_frame_count(self) -> int:
        """Error frames the interface reported (recorded flagged, never decoded)."""
        return int(np.count_nonzero(self._raw.is_error))

    def frames(self, start_ns: int | None = None, end_ns: int | None = None
               ) -> Iterator[can.Message]:
        """Every raw frame (both directions) in recording order, as python-can messages."""
        raw = self._raw
        sel = np.ones(len(raw), dtype=bool)
        if start_ns is not None:
            sel &= raw.log_time_ns >= start_ns
        if end_ns is not None:
            sel &= raw.log_time_ns <= end_ns
        for i in np.flatnonzero(sel).tolist():
            yield raw.message(i)

    # -- signals ---------------------------------------------------------------
    @cached_property
    def _reference(self) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """(frame index, full drive time) of every valid frame carrying a full DriveTime."""
        raw = self._raw
        usable = self._usable
        idx_parts: list[npt.NDArray[np.int64]] = []
        val_parts: list[npt.NDArray[np.int64]] = []
        for name in self.codec.message_names:
            time_field = self.codec.drive_time_layout(name)
            if time_field is None or time_field.name != DRIVE_TIME_SIGNAL:
                continue
            idx = np.flatnonzero(usable & (raw.ids == self.codec.frame_id(name)))
            idx_parts.append(idx)
            val_parts.append(self.codec.signal_rows(name, time_field.name, raw.rows[idx]))
        if not idx_parts:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        idx_all = np.concatenate(idx_parts)
        order = np.argsort(idx_all, kind="stable")
        return idx_all[order], unwrap(np.concatenate(val_parts)[order])

    def message_names(self) -> tuple[str, ...]:
        return self.codec.message_names

    def signals(self, message_name: str, *, start_us: int | None = None,
                end_us: int | None = None) -> SignalArrays:
        """The E2E-valid samples of ``message_name`` with drive times in [start_us, end_us]."""
        try:
            message = self.codec.message(message_name)
        except ProtocolError as exc:
            raise RecordingError(str(exc)) from None
        raw = self._raw
        idx = np.flatnonzero(self._usable & (raw.ids == int(message.frame_id)))
        rows = raw.rows[idx, : int(message.length)]
        columns, _ = self.codec.decode_rows(message_name, rows)
        drive = self._drive_times(message_name, idx, rows)
        keep = np.ones(idx.shape[0], dtype=bool)
        if start_us is not None:
            keep &= drive >= start_us
        if end_us is not None:
            keep &= drive <= end_us
        values: dict[str, npt.NDArray[Any]] = {}
        mux_field, pages = self.codec.multiplexing(message_name)
        mux_values = columns[mux_field] if mux_field is not None else None
        for signal in self.codec.payload_signals(message_name):
            col = columns[signal]
            page = pages.get(signal)
            if page is not None and mux_values is not None:
                col = np.where(np.isin(mux_values, list(page)), col, np.nan)
            values[signal] = col[keep]
        return SignalArrays(message=message_name, drive_time_us=drive[keep],
                            log_time_ns=raw.log_time_ns[idx][keep], values=values)

    def _drive_times(self, name: str, idx: npt.NDArray[np.int64],
                     rows: npt.NDArray[np.uint8]) -> npt.NDArray[np.int64]:
        ref_idx, ref_full = self._reference
        time_field = self.codec.drive_time_layout(name)
        own = None if time_field is None else self.codec.signal_rows(name, time_field.name,
                                                                      rows)
        if ref_idx.size == 0:
            if own is None or time_field is None:
                return np.full(idx.shape[0], NO_DRIVE_TIME, dtype=np.int64)
            return unwrap(own, time_field.length)
        pos = np.searchsorted(ref_idx, idx, side="right") - 1
        ref = ref_full[np.maximum(pos, 0)]
        if own is None or time_field is None:
            return ref
        return place_low_bits(own, ref, time_field.length)

    # -- internals ---------------------------------------------------------------
    def _check_integrity(self) -> tuple[str, ...]:
        """The scan's problems, then those of the metadata against the attachments."""
        scan_result = self._scan
        attachments = [(a.name, bytes(a.data)) for a in scan_result.attachments]
        return (*scan_result.integrity_problems, *metadata_problems(self.metadata, attachments))

    def _load_codec(self) -> Codec:
        dbc_name = next((n for n, a in zip(self.attachments, self._scan.attachments, strict=True)
                         if n.lower().endswith(".dbc") or a.media_type == schemas.DBC_MEDIA_TYPE),
                        None)
        if dbc_name is None:
            damaged = [n for n in self._scan.damaged_attachments if n.lower().endswith(".dbc")]
            what = (f": its attached DBC {damaged[0]!r} is damaged" if damaged
                    else " has no DBC attached")
            self.warnings.append(f"recording {self.path.name}{what}; decoding "
                                 f"with the packaged drivers/actuator.dbc")
            return Codec()
        try:
            return Codec(load_database_string(self.attachments[dbc_name].decode("utf-8")))
        except (ProtocolError, UnicodeDecodeError) as exc:
            self.warnings.append(f"attached DBC {dbc_name!r} is unusable ({exc}); decoding "
                                 f"with the packaged drivers/actuator.dbc")
            return Codec()

    def _check_channels(self) -> None:
        known = set(self.codec.message_names)
        unknown = []
        for ch in self._scan.channels.values():
            if ch.topic == schemas.RAW_TOPIC:
                if ch.message_encoding != schemas.RAW_ENCODING:
                    unknown.append(f"{ch.topic} ({ch.message_encoding})")
            elif ch.topic.startswith(schemas.DECODED_TOPIC_PREFIX):
                if ch.topic[len(schemas.DECODED_TOPIC_PREFIX):] not in known:
                    unknown.append(ch.topic)
            elif ch.topic != schemas.EVENTS_TOPIC:
                unknown.append(ch.topic)
        if unknown:
            self.warnings.append(f"ignoring {len(unknown)} unknown channel(s): "
                                 f"{', '.join(sorted(unknown))}")
        if not any(ch.topic == schemas.RAW_TOPIC for ch in self._scan.channels.values()):
            self.warnings.append(f"recording {self.path.name} has no {schemas.RAW_TOPIC} "
                                 f"channel: no frames or signals to read")

    def warn(self) -> None:
        """Emit :attr:`warnings` as Python warnings (for library users)."""
        for text in self.warnings:
            _warnings.warn(text, stacklevel=2)


def _parse_event(raw: bytes, off: int, warnings: list[str]) -> Event:
    length = int.from_bytes(raw[off + 1: off + 9], "little")
    log_ns = int.from_bytes(raw[off + 15: off + 23], "little")
    body = raw[off + 31: off + 9 + length]
    try:
        record = json.loads(body)
        if not isinstance(record, dict):
            raise ValueError("not an object")
    except ValueError as exc:
        warnings.append(f"unreadable event at log time {log_ns}: {exc}")
        return Event(log_time_ns=log_ns, drive_time_us=None, kind="unreadable", fields={})
    kind = str(record.pop("kind", "unknown"))
    drive = record.pop("drive_time_us", None)
    return Event(log_time_ns=log_ns, drive_time_us=drive if isinstance(drive, int) else None,
                 kind=kind, fields=record)


__all__ = ["CHECK_CODE", "E2E_SIGNALS", "ChannelSummary", "FrameCheck", "Recording",
           "SignalArrays"]
