"""What a scorer sees of a recording: one procedure's window, decoded, in drive time.

:mod:`procedures.scoring` builds these records from an MCAP file; a
procedure's ``score`` only reads them, so scoring stays a pure function of
(recording, spec) and a procedure never touches files.

The drive's force reference is rebuilt from the applied commands
(:class:`ReferenceTimeline`): F*(t) = A* cos(psi*(t) + phi*), where
psi*(t) = integral of 2 pi f* dt is continuous across frequency changes
(piecewise linear between the applied times of the commands).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from drivers.protocol import RATED_FREQUENCY_HZ, DriveState, fault_names
from procedures.frame_faults import FrameFaults, describe_counts, detail_counts

US_PER_S = 1_000_000
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class ForceCommandRecord:
    """One force command of the recording, rebuilt from frames and events."""

    sequence: int
    amplitude_n: float
    frequency_hz: float
    phase_deg: float
    sent_us: int | None  # drive time at which the bench sent it (approximate)
    applied_us: int | None  # drive time it took effect (from the acknowledgement)
    result: int | None  # CommandResult; None: no acknowledgement was recorded
    purpose: str = ""

    @property
    def applied(self) -> bool:
        return self.result == 0 and self.applied_us is not None


@dataclass(frozen=True)
class ReferenceSegment:
    """The reference between one applied command and the next."""

    start_us: int
    amplitude_n: float
    frequency_hz: float
    phase_deg: float
    psi_start_rad: float  # psi*(start_us), unwrapped


@dataclass(frozen=True)
class ReferenceTimeline:
    """The drive's reference F*(t) = A* cos(psi*(t) + phi*) from the applied commands.

    The rule of the firmware (virtual_hw/supervisor.py, module docstring): psi*(0) = 0
    at drive time 0, and before any applied command the set-point is 0 N at the rated
    21.5 Hz (Table 4), phase 0; each ForceCommand acknowledged with Result=0 starts a
    segment at its applied time, psi* staying continuous.
    """

    segments: tuple[ReferenceSegment, ...]

    @classmethod
    def from_commands(cls, commands: Sequence[ForceCommandRecord],
                      initial_frequency_hz: float = RATED_FREQUENCY_HZ) -> ReferenceTimeline:
        applied = sorted((c for c in commands if c.applied), key=lambda c: c.applied_us or 0)
        segments = [ReferenceSegment(0, 0.0, initial_frequency_hz, 0.0, 0.0)]
        for cmd in applied:
            start = int(cmd.applied_us or 0)
            prev = segments[-1]
            psi = prev.psi_start_rad + 2.0 * math.pi * prev.frequency_hz * (
                (start - prev.start_us) / US_PER_S)
            segment = ReferenceSegment(start, cmd.amplitude_n, cmd.frequency_hz,
                                       cmd.phase_deg, psi)
            if start == prev.start_us:
                segments[-1] = segment  # two commands applied at the same drive time
            else:
                segments.append(segment)
        return cls(tuple(segments))

    def __bool__(self) -> bool:
        return bool(self.segments)

    def _index(self, time_us: npt.ArrayLike) -> IntArray:
        starts = np.array([s.start_us for s in self.segments], dtype=np.int64)
        idx = np.searchsorted(starts, np.asarray(time_us, dtype=np.int64), side="right") - 1
        return np.clip(idx, 0, len(self.segments) - 1).astype(np.int64)

    def _column(self, attr: str) -> FloatArray:
        return np.array([getattr(s, attr) for s in self.segments], dtype=np.float64)

    def psi_rad(self, time_us: npt.ArrayLike) -> FloatArray:
        """psi*(t): the integral of 2 pi f* dt (unwrapped), at drive times ``time_us``."""
        t = np.asarray(time_us, dtype=np.int64)
        idx = self._index(t)
        starts = np.array([s.start_us for s in self.segments], dtype=np.int64)[idx]
        psi0 = self._column("psi_start_rad")[idx]
        freq = self._column("frequency_hz")[idx]
        return psi0 + 2.0 * math.pi * freq * ((t - starts) / US_PER_S)

    def phase_rad(self, time_us: npt.ArrayLike) -> FloatArray:
        """psi*(t) + phi*(t): the argument of the reference cosine."""
        idx = self._index(time_us)
        return self.psi_rad(time_us) + np.deg2rad(self._column("phase_deg")[idx])

    def amplitude_n(self, time_us: npt.ArrayLike) -> FloatArray:
        return self._column("amplitude_n")[self._index(time_us)]

    def frequency_hz(self, time_us: npt.ArrayLike) -> FloatArray:
        return self._column("frequency_hz")[self._index(time_us)]

    def phase_deg(self, time_us: npt.ArrayLike) -> FloatArray:
        return self._column("phase_deg")[self._index(time_us)]

    def force_n(self, time_us: npt.ArrayLike) -> FloatArray:
        """The reference force F*(t)."""
        return self.amplitude_n(time_us) * np.cos(self.phase_rad(time_us))

    def segment_at(self, time_us: int) -> ReferenceSegment:
        return self.segments[int(self._index(np.array([time_us]))[0])]


def _empty_f() -> FloatArray:
    return np.zeros(0, dtype=np.float64)


def _empty_i() -> IntArray:
    return np.zeros(0, dtype=np.int64)


@dataclass(frozen=True)
class DataQuality:
    """Thresholds that turn data problems into ERROR outcomes (documented choices)."""

    # Largest tolerated hole in the 1 kHz force telemetry. 20 ms (20 frames, under half a
    # period at 23 Hz) still leaves the sine fit well determined; isolated dropped frames
    # are normal on a loaded bus and handled by the estimators.
    max_force_gap_us: int = 20_000
    # Slow telemetry (10 ms speeds) may miss a few frames; 50 ms is five periods.
    max_speed_gap_us: int = 50_000
    # Most frames from the drive a measured span may hold that were rejected (bad CRC,
    # wrong length, repeated, out of order); more make its measurements ERROR. The
    # spec's [analysis] max_rejected_frames sets it (reason in procedures/table4.toml).
    max_rejected_frames: int = 5
    # CAN IDs (from the recording's DBC) of the TelemetryForce / TelemetrySpeed streams,
    # whose counter jumps a gap's reason reports; None: count every stream's jumps
    force_frame_id: int | None = None
    speed_frame_id: int | None = None


@dataclass(frozen=True)
class ProcedureWindow:
    """One procedure's part of a recording, decoded, in drive time."""

    procedure: str
    parameters: Mapping[str, Any]
    start_us: int
    end_us: int | None  # None: the procedure never ended (aborted run)
    completed: bool
    reason: str  # why it did not complete (from procedure_end), else ""
    commands: tuple[ForceCommandRecord, ...]  # force commands sent inside the window
    reference: ReferenceTimeline  # from every applied command of the recording
    force_time_us: IntArray = field(default_factory=_empty_i)
    force_n: FloatArray = field(default_factory=_empty_f)
    position_time_us: IntArray = field(default_factory=_empty_i)
    position1_deg: FloatArray = field(default_factory=_empty_f)
    position2_deg: FloatArray = field(default_factory=_empty_f)
    speed_time_us: IntArray = field(default_factory=_empty_i)
    speed1_rpm: FloatArray = field(default_factory=_empty_f)
    speed2_rpm: FloatArray = field(default_factory=_empty_f)
    status_time_us: IntArray = field(default_factory=_empty_i)
    state: IntArray = field(default_factory=_empty_i)
    fault_bits: IntArray = field(default_factory=_empty_i)
    # frames from the drive that failed their E2E checks, and counter jumps
    frame_faults: FrameFaults = field(default_factory=FrameFaults.empty)
    quality: DataQuality = field(default_factory=DataQuality)

    # -- selections -------------------------------------------------------
    def force_between(self, start_us: int, end_us: int) -> tuple[IntArray, FloatArray]:
        mask = (self.force_time_us >= start_us) & (self.force_time_us < end_us)
        return self.force_time_us[mask], self.force_n[mask]

    def commands_for(self, purpose: str) -> tuple[ForceCommandRecord, ...]:
        return tuple(c for c in self.commands if c.purpose == purpose)

    # -- data problems ----------------------------------------------------
    def problems(self, start_us: int, end_us: int, *, speed: bool = False) -> list[str]:
        """Why data in [start_us, end_us) cannot be trusted (empty if it can)."""
        q = self.quality
        reasons: list[str] = []
        reasons += _gap_problem("force telemetry", self.force_time_us, start_us, end_us,
                                q.max_force_gap_us, self.frame_faults, q.force_frame_id)
        if speed:
            reasons += _gap_problem("speed telemetry", self.speed_time_us, start_us, end_us,
                                    q.max_speed_gap_us, self.frame_faults, q.speed_frame_id)
        counts = self.frame_faults.rejected_counts(start_us, end_us)
        if sum(counts) > q.max_rejected_frames:
            reasons.append(f"{sum(counts)} rejected frame(s) from the drive "
                           f"({describe_counts(counts)}) in {_span(start_us, end_us)}: "
                           f"expected at most {q.max_rejected_frames} per measured span")
        reasons += self._fault_problem(start_us, end_us)
        return reasons

    def frame_note(self, start_us: int, end_us: int) -> tuple[str, dict[str, float]]:
        """What a usable span held of rejected and lost frames: a note and details.

        ("", {}) when the span is clean. Rejected frames are never used as data; up to
        ``quality.max_rejected_frames`` of them leave the measurement judged, with this
        note in its reason.
        """
        counts = self.frame_faults.rejected_counts(start_us, end_us)
        lost = self.frame_faults.lost_between(start_us, end_us)
        rejected = sum(counts)
        details: dict[str, float] = {}
        notes: list[str] = []
        if rejected:
            details["rejected_frames"] = float(rejected)
            details.update(detail_counts(counts))
            times = self.frame_faults.rejected_times(start_us, end_us)
            at = ", ".join(f"{t / US_PER_S:.3f}" for t in times[:3].tolist())
            notes.append(f"{rejected} rejected frame(s) ({describe_counts(counts)}) not used, "
                         f"within the limit of {self.quality.max_rejected_frames} per span "
                         f"(at {at}{' ...' if times.size > 3 else ''} s)")
        if lost:
            details["lost_frames"] = float(lost)
            notes.append(f"{lost} frame(s) lost (counter jumps), no telemetry gap above "
                         f"the limit")
        return "; ".join(notes), details

    def _fault_problem(self, start_us: int, end_us: int) -> list[str]:
        if self.status_time_us.size == 0:
            return []
        # the status sample before the interval tells the state at its start
        first = max(0, int(np.searchsorted(self.status_time_us, start_us, side="right")) - 1)
        last = int(np.searchsorted(self.status_time_us, end_us, side="left"))
        states = self.state[first:last]
        faults = self.fault_bits[first:last]
        bad = (states == DriveState.FAULT) | (faults != 0)
        if not np.any(bad):
            return []
        at = int(self.status_time_us[first:last][bad][0])
        bits = int(np.bitwise_or.reduce(faults[bad]))
        names = ", ".join(fault_names(bits)) or "no fault bits"
        return [f"drive fault at {at / US_PER_S:.3f} s ({names})"]


def _span(start_us: int, end_us: int) -> str:
    return f"{start_us / US_PER_S:.3f}..{end_us / US_PER_S:.3f} s"


def _gap_problem(label: str, times: IntArray, start_us: int, end_us: int,
                 max_gap_us: int, faults: FrameFaults, frame_id: int | None) -> list[str]:
    inside = times[(times >= start_us) & (times < end_us)]
    edges = np.concatenate(([start_us], inside, [end_us])).astype(np.int64)
    gaps = np.diff(edges)
    if gaps.size == 0 or int(gaps.max()) <= max_gap_us:
        return []
    worst = int(np.argmax(gaps))
    gap_start, gap_end = int(edges[worst]), int(edges[worst + 1])
    # the frame after a counter jump closes the hole (placed within a sample of its end)
    lost = faults.lost_between(gap_start, gap_end + _PLACEMENT_SLACK_US, frame_id)
    counts = faults.rejected_counts(gap_start, gap_end + _PLACEMENT_SLACK_US)
    if lost:
        found = f"counter jump: at least {lost} frame(s) of the stream lost"
    elif sum(counts):  # the 4-bit counter moved by more than 7 (or by 0): not countable
        found = (f"counters out of step after it: {sum(counts)} frame(s) rejected "
                 f"({describe_counts(counts)}), the loss cannot be counted")
    elif gap_end >= end_us:
        found = "no frame of the stream after it in the span"
    else:  # a hole of exactly a multiple of 16 frames leaves the 4-bit counter in step
        found = "no counter jump: the drive did not send them"
    if lost and sum(counts):
        found += f"; {sum(counts)} rejected frame(s) in the gap ({describe_counts(counts)})"
    return [f"{label} gap of {gaps[worst] / 1000:.0f} ms at {gap_start / US_PER_S:.3f} s "
            f"(expected at most {max_gap_us / 1000:.0f} ms; {found})"]


# rejected and jumped frames are placed at the last valid force sample before them
_PLACEMENT_SLACK_US = 1_000
