"""The supervisor's references in closed form over one segment of drive time.

A *segment* is a stretch of drive time in one :class:`Mode` without an event
(watchdog expiry, end of a ramp) inside it; virtual_hw.supervisor.Supervisor plans
its references segment by segment and handles the events in between. This module
holds the modes, their DriveState, and the closed forms of each reference row
(mean angle theta_m*, half difference e* (eq. 6) and its rate, speed w*) as
functions of the segment's anchors (start time, speeds, angles, the psi* anchor,
the set-point), plus :meth:`SegmentReferences._fill`, which writes a segment's
columns of the reference matrix (with the constant-segment shortcut). The
anchors are set by the supervisor's transitions; nothing here changes them but
the FORCE_IN -> RUN switch inside a segment.
"""

from __future__ import annotations

import enum
import math

import numpy as np

from drivers.protocol import DriveState
from virtual_hw.supervisor_records import (
    HALF_PI,
    R_DE,
    R_E,
    R_ENABLED,
    R_THETA,
    R_W,
    US,
    FloatArray,
    ForceSetPoint,
    IntArray,
    SupervisorConfig,
)


class Mode(enum.Enum):
    IDLE = "idle"  # at rest, loops off (DISABLED or FAULT)
    SPEED_UP = "speed_up"  # dwell, then speed ramp at e* = pi/2
    FORCE_IN = "force_in"  # at w*, e* falling to its commanded value
    RUN = "run"  # at w*, e* as commanded
    FORCE_OUT = "force_out"  # at w*, e* rising to pi/2
    SPEED_DOWN = "speed_down"  # speed falling to 0, e* = pi/2


LOCKED_MODES = (Mode.SPEED_UP, Mode.FORCE_IN, Mode.RUN, Mode.FORCE_OUT)
STATE_OF_MODE = {
    Mode.IDLE: DriveState.DISABLED, Mode.SPEED_UP: DriveState.SPIN_UP,
    Mode.FORCE_IN: DriveState.SPIN_UP, Mode.RUN: DriveState.RUNNING,
    Mode.FORCE_OUT: DriveState.STOPPING, Mode.SPEED_DOWN: DriveState.STOPPING,
}


class SegmentReferences:
    """Closed forms of the references within the current mode's segment (a base of
    virtual_hw.supervisor.Supervisor, which owns and sets the anchors below)."""

    config: SupervisorConfig
    constant_segment_shortcut: bool
    _mode: Mode
    _t0: int  # start of the current mode (or of its speed ramp)
    _w0: float  # speed at the start of a ramp
    _e0: float  # e* at the start of FORCE_OUT
    _theta0: float  # held / SPEED_DOWN start mean angle
    _turns: float  # whole turns (rad) subtracted from psi* + phi* in locked modes
    _faulted: bool
    _fault_bits: int
    _set_point: ForceSetPoint
    _omega: float  # w* (rad/s, with the frequency_scale defect)
    _psi_anchor: float  # psi* at _psi_t
    _psi_t: int
    _amp0: float  # effective amplitude at _amp_t (the start of a slew)
    _amp_t: int

    def _enter(self, mode: Mode, t: int) -> None:
        self._mode = mode
        self._t0 = t


    def _state_of(self, mode: Mode) -> DriveState:
        if self._faulted:
            return DriveState.FAULT
        return STATE_OF_MODE[mode]

    def _phi(self) -> float:
        return math.radians(self._set_point.phase_deg + self.config.phase_offset_deg)

    def _psi_at(self, t: int) -> float:
        return self._psi_anchor + self._omega * ((t - self._psi_t) * US)

    def _psi(self, t: IntArray) -> FloatArray:
        return np.asarray(self._psi_anchor + self._omega * ((t - self._psi_t) * US), dtype=float)

    def _amplitude(self, t: IntArray) -> FloatArray:
        target = self._set_point.amplitude_n
        slew = self.config.amplitude_slew_n_per_s
        if slew is None or self._amp0 == target:
            return np.full(t.shape, target)
        step = np.minimum((t - self._amp_t) * US * slew, abs(target - self._amp0))
        result: FloatArray = self._amp0 + math.copysign(1.0, target - self._amp0) * step
        return result

    def _amplitude_rate(self, t: IntArray) -> FloatArray:
        target = self._set_point.amplitude_n
        slew = self.config.amplitude_slew_n_per_s
        if slew is None or self._amp0 == target:
            return np.zeros(t.shape)
        moving = (t - self._amp_t) * US * slew < abs(target - self._amp0)
        return np.where(moving, math.copysign(slew, target - self._amp0), 0.0)

    def _force_capacity(self) -> float:
        return 4.0 * self.config.eccentric_moment_kg_m * self._omega * self._omega

    def _target_half_difference(self, t: IntArray) -> FloatArray:
        """Eq. (6) with the effective amplitude."""
        ratio = np.clip(self._amplitude(t) / self._force_capacity(), 0.0, 1.0)
        return np.arccos(ratio)

    def _target_half_difference_rate(self, t: IntArray) -> FloatArray:
        ratio = np.clip(self._amplitude(t) / self._force_capacity(), 0.0, 1.0)
        denom = np.sqrt(np.maximum(1.0 - ratio * ratio, 1e-12))
        result: FloatArray = np.where(
            ratio < 1.0, -self._amplitude_rate(t) / self._force_capacity() / denom, 0.0
        )
        return result

    def _force_in_line(self, t: IntArray) -> FloatArray:
        rate = self.config.force_ramp_rate_rad_s
        return np.asarray(HALF_PI - rate * ((t - self._t0) * US), dtype=float)

    def _speed_up_speed(self, t: IntArray) -> FloatArray:
        a = self.config.spin_up_acceleration_rad_s2
        tau = np.maximum(t - self._t0, 0) * US
        result: FloatArray = np.minimum(self._w0 + a * tau, self._omega)
        return result

    def _half_difference(self, t: IntArray) -> FloatArray:
        mode = self._mode
        if mode is Mode.FORCE_IN:
            return np.maximum(self._force_in_line(t), self._target_half_difference(t))
        if mode is Mode.RUN:
            return self._target_half_difference(t)
        if mode is Mode.FORCE_OUT:
            rate = self.config.force_ramp_rate_rad_s
            return np.minimum(self._e0 + rate * ((t - self._t0) * US), HALF_PI)
        return np.full(t.shape, HALF_PI)

    def _mean_angle(self, t: IntArray) -> FloatArray:
        mode = self._mode
        if mode is Mode.IDLE:
            return np.full(t.shape, self._theta0)
        if mode is Mode.SPEED_DOWN:
            d = self.config.stop_deceleration_rad_s2
            tau = np.minimum((t - self._t0) * US, self._w0 / d)
            result: FloatArray = self._theta0 + self._w0 * tau - 0.5 * d * tau * tau
            return result
        locked: FloatArray = self._psi(t) + self._phi() - self._turns
        if mode is Mode.SPEED_UP:
            a = self.config.spin_up_acceleration_rad_s2
            lead = (self._omega - self._speed_up_speed(t)) ** 2 / (2.0 * a)
            dwelling = t < self._t0
            at_start = self._psi_at(self._t0) + self._phi() - self._turns + self._lead_at_t0()
            return np.where(dwelling, at_start, locked + lead)
        return locked

    def _lead_at_t0(self) -> float:
        a = self.config.spin_up_acceleration_rad_s2
        return (self._omega - self._w0) ** 2 / (2.0 * a)

    def _mean_angle_now(self, t: int) -> float:
        return float(self._mean_angle(np.array([t], dtype=np.int64))[0])

    def _speed(self, t: IntArray) -> FloatArray:
        mode = self._mode
        if mode is Mode.IDLE:
            return np.zeros(t.shape)
        if mode is Mode.SPEED_UP:
            return self._speed_up_speed(t)
        if mode is Mode.SPEED_DOWN:
            d = self.config.stop_deceleration_rad_s2
            return np.maximum(self._w0 - d * ((t - self._t0) * US), 0.0)
        return np.full(t.shape, self._omega)

    def _half_difference_rate(self, t: IntArray) -> FloatArray:
        mode = self._mode
        rate = self.config.force_ramp_rate_rad_s
        if mode is Mode.FORCE_IN:
            on_line = self._force_in_line(t) > self._target_half_difference(t)
            return np.where(on_line, -rate, self._target_half_difference_rate(t))
        if mode is Mode.RUN:
            return self._target_half_difference_rate(t)
        if mode is Mode.FORCE_OUT:
            return np.where(self._half_difference(t) < HALF_PI, rate, 0.0)
        return np.zeros(t.shape)

    def _fill(self, times: IntArray, start: int, stop: int, rows: FloatArray,
              state: IntArray, bits: IntArray) -> None:
        """Fill columns [start, stop) (all before the next event) for the current mode."""
        mode = self._mode
        t = times[start:stop]
        if mode is Mode.FORCE_IN:
            reached = self._force_in_line(t) <= self._target_half_difference(t)
            if reached.any():
                k = int(np.argmax(reached))
                if k:
                    self._fill(times, start, start + k, rows, state, bits)
                self._enter(Mode.RUN, int(t[k]))
                self._fill(times, start + k, stop, rows, state, bits)
                return
        state[start:stop] = int(STATE_OF_MODE[mode] if not self._faulted else DriveState.FAULT)
        bits[start:stop] = self._fault_bits
        rows[R_ENABLED, start:stop] = 0.0 if mode is Mode.IDLE else 1.0
        if self.constant_segment_shortcut and self._fill_constant(t, mode, rows[:, start:stop]):
            return
        rows[R_THETA, start:stop] = self._mean_angle(t)
        rows[R_E, start:stop] = self._half_difference(t)
        rows[R_DE, start:stop] = self._half_difference_rate(t)
        rows[R_W, start:stop] = self._speed(t)

    def _locked_angle_into(self, t: IntArray, out: FloatArray) -> None:
        """The locked mean angle of :meth:`_mean_angle` (psi* + phi* - turns), in place:
        the same operations in the same order."""
        np.subtract(t, self._psi_t, out=out, casting="unsafe")
        out *= US
        out *= self._omega
        out += self._psi_anchor
        out += self._phi()
        out -= self._turns

    def _fill_constant(self, t: IntArray, mode: Mode, rows: FloatArray) -> bool:
        """Shortcut of :meth:`_fill` for the segments whose references, but the mean
        angle (and the speed while spinning up), are constant: at rest, spinning up,
        running at a settled amplitude. Each constant is evaluated once and each
        varying row with the same numpy operations as the elementwise path, so the
        values are bit-identical to it. Returns False where it does not apply."""
        if mode is Mode.IDLE:
            rows[R_THETA] = self._theta0
            rows[R_E] = HALF_PI
            rows[R_DE] = 0.0
            rows[R_W] = 0.0
            return True
        if mode is Mode.SPEED_UP:  # the ramp's speed evaluated once, e* = pi/2
            speed = self._speed_up_speed(t)
            theta = rows[R_THETA]
            self._locked_angle_into(t, theta)
            theta += (self._omega - speed) ** 2 / (2.0 * self.config.spin_up_acceleration_rad_s2)
            if t.shape[0] and t[0] < self._t0:  # dwelling samples: as in _mean_angle
                at_start = (self._psi_at(self._t0) + self._phi() - self._turns
                            + self._lead_at_t0())
                rows[R_THETA] = np.where(t < self._t0, at_start, theta)
            rows[R_E] = HALF_PI
            rows[R_DE] = 0.0
            rows[R_W] = speed
            return True
        if mode is not Mode.RUN:
            return False
        target = self._set_point.amplitude_n
        if not (self.config.amplitude_slew_n_per_s is None or self._amp0 == target):
            return False
        self._locked_angle_into(t, rows[R_THETA])
        # Eq. (6) at the constant amplitude (_target_half_difference), its rate
        # (_target_half_difference_rate with a zero amplitude rate: -0.0 unless saturated).
        capacity = self._force_capacity()
        ratio = min(max(target / capacity, 0.0), 1.0)
        rows[R_E] = np.arccos(np.float64(ratio))
        rows[R_DE] = -0.0 if ratio < 1.0 else 0.0
        rows[R_W] = self._omega
        return True


__all__ = ["LOCKED_MODES", "STATE_OF_MODE", "Mode", "SegmentReferences"]
