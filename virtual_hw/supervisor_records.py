"""Records of the firmware supervisor: its configuration, set-points, reference plans.

Also :func:`reference_phase_rad`, the rule by which the scorer rebuilds the
drive's reference phase psi*(t) from the acknowledged commands (see
:mod:`virtual_hw.supervisor`). Re-exported there; import from either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from drivers.limits import NOMINAL_ECCENTRIC_MOMENT_KG_M
from drivers.protocol import RATED_FREQUENCY_HZ
from virtual_hw.errors import ParameterError

HALF_PI = 0.5 * math.pi
TWO_PI = 2.0 * math.pi
US = 1e-6  # seconds per microsecond

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# -- rows of a reference matrix (one column per planned time; Supervisor.plan_into) --
# The block kernel (virtual_hw.kernel.run_block) reads this layout directly; the
# "enabled" row holds 1.0 (loops active) or 0.0.
REFERENCE_ROWS = ("mean_angle", "half_difference", "half_difference_rate", "speed", "enabled")
R_THETA, R_E, R_DE, R_W, R_ENABLED = range(5)
N_REFERENCE = len(REFERENCE_ROWS)


@dataclass(frozen=True)
class SupervisorConfig:
    """Rates and timeouts of the firmware's supervisor (all defaults documented)."""

    # Five heartbeat periods (DBC: 50 ms): four lost heartbeats in a row are tolerated.
    watchdog_timeout_us: int = 250_000
    # Load-side speed ramp at enable: 0 -> 135 rad/s (21.5 Hz) in 0.9 s, well inside the
    # motor's torque for the eccentric loads (chosen, the paper gives no spin-up time).
    spin_up_acceleration_rad_s2: float = 150.0
    # Load-side deceleration when stopping (same as the spin-up, for the same reason).
    stop_deceleration_rad_s2: float = 150.0
    # e* moves between its commanded value and pi/2 at (pi/2) / force_ramp_time_s: full
    # force to zero in 0.2 s (DESIGN.md: the watchdog "ramps the force to zero").
    force_ramp_time_s: float = 0.2
    # None: an amplitude set-point applies in one step; a number (N/s) slews it (defect).
    amplitude_slew_n_per_s: float | None = None
    # m r of one eccentric wheel used in eq. (6) (the nominal actuator's, drivers/limits.py).
    eccentric_moment_kg_m: float = NOMINAL_ECCENTRIC_MOMENT_KG_M
    # Defects of the reference generation: 1.0 and 0.0 are the nominal firmware.
    frequency_scale: float = 1.0
    phase_offset_deg: float = 0.0
    # Set-point frequency before any ForceCommand (rated frequency, paper Table 4).
    initial_frequency_hz: float = RATED_FREQUENCY_HZ

    def __post_init__(self) -> None:
        positive = {
            "watchdog_timeout_us": self.watchdog_timeout_us,
            "spin_up_acceleration_rad_s2": self.spin_up_acceleration_rad_s2,
            "stop_deceleration_rad_s2": self.stop_deceleration_rad_s2,
            "force_ramp_time_s": self.force_ramp_time_s,
            "eccentric_moment_kg_m": self.eccentric_moment_kg_m,
            "frequency_scale": self.frequency_scale,
            "initial_frequency_hz": self.initial_frequency_hz,
        }
        if self.amplitude_slew_n_per_s is not None:
            positive["amplitude_slew_n_per_s"] = self.amplitude_slew_n_per_s
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ParameterError(f"{name}: expected a finite number > 0, but got {value}")
        if not math.isfinite(self.phase_offset_deg):
            raise ParameterError(
                f"phase_offset_deg: expected a finite number, but got {self.phase_offset_deg}"
            )

    @property
    def force_ramp_rate_rad_s(self) -> float:
        """Rate of e* during force ramps (rad/s)."""
        return HALF_PI / self.force_ramp_time_s


@dataclass(frozen=True)
class ForceSetPoint:
    amplitude_n: float
    frequency_hz: float
    phase_deg: float


@dataclass(frozen=True)
class ReferencePlan:
    """References at each planned drive time (arrays of equal length)."""

    times_us: IntArray
    mean_angle_rad: FloatArray  # theta_m*
    half_difference_rad: FloatArray  # e* = dtheta*/2; pi/2 is zero force
    half_difference_rate_rad_s: FloatArray  # de*/dt (feed-forward of the difference loop)
    speed_rad_s: FloatArray  # w*, load-side speed feed-forward
    state: IntArray  # DriveState values
    fault_bits: IntArray
    enabled: npt.NDArray[np.bool_]  # loops active

    @property
    def theta1_rad(self) -> FloatArray:
        return self.mean_angle_rad + self.half_difference_rad

    @property
    def theta2_rad(self) -> FloatArray:
        return self.mean_angle_rad - self.half_difference_rad


def reference_phase_rad(
    t_us: npt.ArrayLike,
    applied_times_us: npt.ArrayLike,
    frequencies_hz: npt.ArrayLike,
    initial_frequency_hz: float = RATED_FREQUENCY_HZ,
) -> FloatArray:
    """psi*(t) rebuilt from the applied ForceCommands (the rule of the module docstring).

    ``applied_times_us`` must be non-decreasing full (unwrapped) drive times.
    """
    t = np.asarray(t_us, dtype=np.int64)
    starts = np.concatenate(([0], np.asarray(applied_times_us, dtype=np.int64)))
    freqs = np.concatenate(([initial_frequency_hz], np.asarray(frequencies_hz, dtype=float)))
    if np.any(np.diff(starts) < 0):
        raise ValueError("expected non-decreasing applied times, but got a decrease")
    omega = TWO_PI * freqs
    # psi at each segment start, accumulated from exact integer durations.
    durations = np.diff(starts) * US
    psi_at_start = np.concatenate(([0.0], np.cumsum(omega[:-1] * durations)))
    index = np.searchsorted(starts, t, side="right") - 1
    index = np.clip(index, 0, None)
    result: FloatArray = psi_at_start[index] + omega[index] * ((t - starts[index]) * US)
    return result


__all__ = [
    "HALF_PI",
    "N_REFERENCE",
    "REFERENCE_ROWS",
    "R_DE",
    "R_E",
    "R_ENABLED",
    "R_THETA",
    "R_W",
    "TWO_PI",
    "US",
    "FloatArray",
    "ForceSetPoint",
    "IntArray",
    "ReferencePlan",
    "SupervisorConfig",
    "reference_phase_rad",
]
