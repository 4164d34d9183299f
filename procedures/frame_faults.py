"""Frames from the drive that scoring never uses, and counter jumps, placed in drive time.

The recording reader classifies every raw frame by its E2E check (CRC, length, rolling
counter; the rules of :mod:`drivers.e2e`) and hands out values of usable frames only; its
``frame_checks`` (a :class:`drivers.e2e.ClassifiedFrames`) are the per-frame outcomes.
This module takes those outcomes of the frames *received from the drive* and keeps, in
drive time:

* the *rejected* frames: bad CRC, wrong length, repeated, out of order. Their values
  never reach a measurement; a burst of them in a measured span (more than the spec's
  ``[analysis] max_rejected_frames``) makes the span's measurements ERROR, fewer are
  reported in the measurement's reason and details;
* the *lost* frames (counter jumps, counted on the frame after the loss): the hole they
  leave is judged by the gap rule (``max_gap_s``), whose reason says how many were lost.

Frames with an ID outside the DBC carry no data of any span; they are counted by the
reader (``frame_stats``, ``bench inspect``) but not here.

Rejected frames have no trustworthy drive time (their payload is not trusted), so each
is placed at the drive time of the last valid TelemetryForce sample received before it
(by host receive time): within about one telemetry period of where it arrived.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import can
import numpy as np
import numpy.typing as npt

from drivers.codec import Codec, classify_messages
from drivers.e2e import CHECK_CODE, SKIPPED, ClassifiedFrames, FrameCheck, FrameStats

IntArray = npt.NDArray[np.int64]

REJECTED_CHECKS: tuple[FrameCheck, ...] = (
    FrameCheck.BAD_CRC, FrameCheck.WRONG_LENGTH, FrameCheck.REPEATED, FrameCheck.OUT_OF_ORDER,
)
REJECTED_LABELS: tuple[str, ...] = ("bad CRC", "wrong length", "repeated", "out of order")
_DETAIL_KEYS: tuple[str, ...] = ("bad_crc", "wrong_length", "repeated", "out_of_order")


def _empty() -> IntArray:
    return np.zeros(0, dtype=np.int64)


@dataclass(frozen=True)
class FrameFaults:
    """Rejected and lost frames from the drive, in (approximate) drive time, sorted."""

    rejected_time_us: IntArray
    rejected_kind: IntArray  # index into REJECTED_CHECKS
    lost_time_us: IntArray  # drive time of the frame after each counter jump
    lost_count: IntArray  # frames lost before it (a lower bound after a long hole)
    lost_frame_id: IntArray  # CAN ID of the stream that jumped

    @classmethod
    def empty(cls) -> FrameFaults:
        return cls(_empty(), _empty(), _empty(), _empty(), _empty())

    @classmethod
    def from_times(cls, rejected_time_us: npt.ArrayLike,
                   kind: FrameCheck = FrameCheck.BAD_CRC) -> FrameFaults:
        """Rejected frames of one kind at the given drive times (for building windows)."""
        times = np.sort(np.asarray(rejected_time_us, dtype=np.int64))
        kinds = np.full(times.shape[0], REJECTED_CHECKS.index(kind), dtype=np.int64)
        return cls(times, kinds, _empty(), _empty(), _empty())

    def between(self, start_us: int, end_us: int) -> FrameFaults:
        """The faults with drive times in [start_us, end_us]."""
        r = (self.rejected_time_us >= start_us) & (self.rejected_time_us <= end_us)
        lo = (self.lost_time_us >= start_us) & (self.lost_time_us <= end_us)
        return FrameFaults(self.rejected_time_us[r], self.rejected_kind[r],
                           self.lost_time_us[lo], self.lost_count[lo], self.lost_frame_id[lo])

    def rejected_counts(self, start_us: int, end_us: int) -> tuple[int, ...]:
        """Rejected frames in [start_us, end_us), per kind of :data:`REJECTED_CHECKS`."""
        inside = (self.rejected_time_us >= start_us) & (self.rejected_time_us < end_us)
        tally = np.bincount(self.rejected_kind[inside], minlength=len(REJECTED_CHECKS))
        return tuple(int(v) for v in tally[: len(REJECTED_CHECKS)])

    def lost_between(self, start_us: int, end_us: int, frame_id: int | None = None) -> int:
        """Frames lost (counter jumps) with the next frame in [start_us, end_us]."""
        sel = (self.lost_time_us >= start_us) & (self.lost_time_us <= end_us)
        if frame_id is not None:
            sel &= self.lost_frame_id == frame_id
        return int(self.lost_count[sel].sum())


def describe_counts(counts: tuple[int, ...]) -> str:
    """``"bad CRC 3, repeated 1"`` for per-kind counts of :data:`REJECTED_CHECKS`."""
    return ", ".join(f"{label} {n}" for label, n in zip(REJECTED_LABELS, counts, strict=True)
                     if n)


def detail_counts(counts: tuple[int, ...]) -> dict[str, float]:
    """Per-kind counts as measurement details (``rejected_bad_crc`` ...), non-zero only."""
    return {f"rejected_{key}": float(n) for key, n in zip(_DETAIL_KEYS, counts, strict=True)
            if n}


# -- from a recording --------------------------------------------------------------------
class FrameRecording(Protocol):
    """What this module reads of a recording: its E2E counts, codec and raw frames."""

    @property
    def frame_stats(self) -> Mapping[str, FrameStats]: ...

    @property
    def codec(self) -> Codec: ...

    def frames(self) -> Iterable[can.Message]: ...


@runtime_checkable
class ClassifiedRecording(Protocol):
    """A recording that also hands out its per-frame E2E outcomes (the reader does)."""

    @property
    def frame_checks(self) -> ClassifiedFrames: ...


def frame_faults_of(recording: FrameRecording, force_log_ns: IntArray,
                    force_drive_us: IntArray) -> FrameFaults:
    """The rejected and lost frames from the drive in ``recording`` (a reader Recording).

    ``force_log_ns`` / ``force_drive_us``: host and drive times of the valid
    TelemetryForce samples, to place each frame in drive time.
    """
    stats = recording.frame_stats.get("rx")
    if stats is None or force_log_ns.size == 0:
        return FrameFaults.empty()
    if stats.bad_crc + stats.wrong_length + stats.repeated + stats.out_of_order \
            + stats.lost == 0:
        return FrameFaults.empty()
    rx = _rx_checks(recording)
    order = np.argsort(force_log_ns, kind="stable")
    ref_log, ref_drive = force_log_ns[order], force_drive_us[order]

    def place(log_ns: IntArray) -> IntArray:
        pos = np.searchsorted(ref_log, log_ns, side="right") - 1
        return ref_drive[np.clip(pos, 0, None)].astype(np.int64)

    codes = np.array([CHECK_CODE[c] for c in REJECTED_CHECKS], dtype=np.int64)
    check = rx.code.astype(np.int64)
    rejected = np.isin(check, codes)
    r_time = place(rx.log_time_ns[rejected])
    kind_of = np.full(len(CHECK_CODE), -1, dtype=np.int64)  # FrameCheck code -> kind
    kind_of[codes] = np.arange(codes.size)
    r_kind = kind_of[check[rejected]]
    jumped = rx.lost_before > 0
    l_time = place(rx.log_time_ns[jumped])
    ro, lo = np.argsort(r_time, kind="stable"), np.argsort(l_time, kind="stable")
    return FrameFaults(r_time[ro], r_kind[ro], l_time[lo], rx.lost_before[jumped][lo],
                       rx.frame_id[jumped][lo].astype(np.int64))


def _rx_checks(recording: FrameRecording) -> ClassifiedFrames:
    """Per-frame E2E outcomes of the frames received from the drive.

    The reader's own per-frame classification (``frame_checks``) when it has one;
    otherwise every frame of ``recording.frames()`` is classified again with the same
    rules (:func:`drivers.codec.classify_messages`).
    """
    if isinstance(recording, ClassifiedRecording):
        checks = recording.frame_checks
    else:
        checks = classify_messages(recording.codec, recording.frames())
    sel = np.asarray(checks.is_rx, dtype=bool) & (checks.code != SKIPPED)
    return ClassifiedFrames(frame_id=checks.frame_id[sel], is_rx=checks.is_rx[sel],
                            code=checks.code[sel], lost_before=checks.lost_before[sel],
                            log_time_ns=checks.log_time_ns[sel])
