"""Bounded in-memory telemetry of the drive client, handed out as numpy arrays.

The client keeps only the recent past (a ring buffer per telemetry stream);
the MCAP recording is the record of truth. Snapshots are frozen copies.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Int64Array = npt.NDArray[np.int64]
# the cycle times of drivers/actuator.dbc (GenMsgCycleTime), when no codec gives them
DEFAULT_CYCLE_TIMES_US: dict[str, int] = {
    "TelemetryForce": 1_000, "TelemetryPosition": 1_000, "TelemetrySpeed": 10_000,
    "TelemetryCurrent": 10_000, "DriveStatus": 20_000,
}
FloatArray = npt.NDArray[np.float64]


class RingColumns:
    """Fixed-capacity ring of rows ``(time_us, value_1, ..., value_k)``; oldest rows drop off.

    ``append`` is called from the receive thread, ``snapshot`` from any thread.
    """

    def __init__(self, capacity: int, value_count: int, value_dtype: type = np.float64) -> None:
        if capacity <= 0:
            raise ValueError(f"expected a positive capacity, but got {capacity}")
        self.capacity = capacity
        self._time = np.zeros(capacity, dtype=np.int64)
        self._values: npt.NDArray[np.generic] = np.zeros((capacity, value_count),
                                                         dtype=value_dtype)
        self._next = 0
        self._count = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return self._count

    def append(self, time_us: int, *values: float) -> None:
        with self._lock:
            index = self._next
            self._time[index] = time_us
            self._values[index] = values
            self._next = (index + 1) % self.capacity
            self._count = min(self._count + 1, self.capacity)

    def extend(self, time_us: npt.ArrayLike, values: npt.ArrayLike) -> None:
        """Append rows at once: ``time_us[n]`` and ``values[n, k]``; as ``n`` appends."""
        times = np.asarray(time_us, dtype=np.int64)
        n = int(times.shape[0])
        if n == 0:
            return
        rows = np.asarray(values).reshape(n, -1)
        if n > self.capacity:  # only the newest rows survive
            times, rows, skipped = times[-self.capacity:], rows[-self.capacity:], n - self.capacity
        else:
            skipped = 0
        with self._lock:
            index = (self._next + skipped) % self.capacity
            slots = (index + np.arange(times.shape[0])) % self.capacity
            self._time[slots] = times
            self._values[slots] = rows
            self._next = (index + times.shape[0]) % self.capacity
            self._count = min(self._count + n, self.capacity)

    def clear(self) -> None:
        with self._lock:
            self._next = 0
            self._count = 0

    def snapshot(self) -> tuple[Int64Array, npt.NDArray[np.generic]]:
        """Copies of the stored rows in arrival order: ``(time_us, values[n, k])``."""
        with self._lock:
            if self._count < self.capacity:
                order = np.arange(self._count)
            else:
                order = (np.arange(self.capacity) + self._next) % self.capacity
            return self._time[order].copy(), self._values[order].copy()

    def newest_time(self) -> int | None:
        """The time of the row appended last (``None`` when empty)."""
        with self._lock:
            return int(self._time[self._next - 1]) if self._count else None

    def last_values(self, count: int) -> npt.NDArray[np.generic]:
        """The values of the newest ``count`` rows (fewer if not that many)."""
        with self._lock:
            n = min(count, self._count)
            idx = (np.arange(self._next - n, self._next)) % self.capacity
            return self._values[idx].copy()


@dataclass(frozen=True)
class ForceSeries:
    time_us: Int64Array
    force_n: FloatArray


@dataclass(frozen=True)
class PositionSeries:
    time_us: Int64Array
    position1_deg: FloatArray
    position2_deg: FloatArray


@dataclass(frozen=True)
class SpeedSeries:
    time_us: Int64Array
    speed1_rpm: FloatArray
    speed2_rpm: FloatArray


@dataclass(frozen=True)
class CurrentSeries:
    time_us: Int64Array
    current1_a: FloatArray
    current2_a: FloatArray


@dataclass(frozen=True)
class StatusSeries:
    time_us: Int64Array
    state: Int64Array
    fault_bits: Int64Array


@dataclass(frozen=True)
class TelemetrySnapshot:
    """Recent telemetry, each stream on the full (unwrapped) drive-time axis in us."""

    force: ForceSeries
    positions: PositionSeries
    speeds: SpeedSeries
    currents: CurrentSeries
    status: StatusSeries


class TelemetryStore:
    """The client's ring buffers, sized for ``history_s`` seconds of each stream."""

    def __init__(self, history_s: float = 60.0,
                 cycle_times_us: Mapping[str, int | None] | None = None) -> None:
        """``cycle_times_us``: the DBC cycle time of each message
        (:meth:`drivers.codec.Codec.cycle_time_us`); default: those of drivers/actuator.dbc."""
        if not history_s > 0:
            raise ValueError(f"expected history_s > 0, but got {history_s}")
        cycles = {**DEFAULT_CYCLE_TIMES_US, **{k: v for k, v in (cycle_times_us or {}).items()
                                               if v}}

        def capacity(message: str, factor: int = 1) -> int:
            return max(1, int(history_s * 1e6 / cycles[message])) * factor

        self.force = RingColumns(capacity("TelemetryForce"), 1)
        self.positions = RingColumns(capacity("TelemetryPosition"), 2)
        self.speeds = RingColumns(capacity("TelemetrySpeed"), 2)
        self.currents = RingColumns(capacity("TelemetryCurrent"), 2)
        # DriveStatus: more in lockstep (one at the end of every grant as well)
        self.status = RingColumns(capacity("DriveStatus", 4), 2, np.int64)

    def clear(self) -> None:
        for ring in (self.force, self.positions, self.speeds, self.currents, self.status):
            ring.clear()

    def newest_time(self) -> int | None:
        """Drive time of the newest telemetry sample of any stream (``None`` when empty)."""
        times = [t for ring in (self.force, self.positions, self.speeds, self.currents)
                 if (t := ring.newest_time()) is not None]
        return max(times, default=None)

    def snapshot(self) -> TelemetrySnapshot:
        f_t, f_v = self.force.snapshot()
        p_t, p_v = self.positions.snapshot()
        s_t, s_v = self.speeds.snapshot()
        c_t, c_v = self.currents.snapshot()
        st_t, st_v = self.status.snapshot()
        return TelemetrySnapshot(
            force=ForceSeries(f_t, f_v[:, 0].astype(np.float64)),
            positions=PositionSeries(p_t, p_v[:, 0].astype(np.float64),
                                     p_v[:, 1].astype(np.float64)),
            speeds=SpeedSeries(s_t, s_v[:, 0].astype(np.float64), s_v[:, 1].astype(np.float64)),
            currents=CurrentSeries(c_t, c_v[:, 0].astype(np.float64),
                                   c_v[:, 1].astype(np.float64)),
            status=StatusSeries(st_t, st_v[:, 0].astype(np.int64), st_v[:, 1].astype(np.int64)),
        )

    def force_amplitude_estimate(self, samples: int = 200) -> float | None:
        """Rough amplitude of the newest ``samples`` force samples: sqrt(2) * RMS about the mean.

        200 samples at 1 kHz span 4 periods at 19..23 Hz; good enough for a progress line,
        never used for scoring.
        """
        values = self.force.last_values(samples)
        if values.shape[0] < samples // 2:
            return None
        column = values[:, 0].astype(np.float64)
        return float(np.sqrt(2.0) * np.std(column))
