"""The drive firmware's control loops (paper Figs. 3 and 4), as numba functions.

Cascade per side: position P (load angle, 14-bit absolute encoder) -> load speed
reference w_l* (plus the feed-forward w* and de*/dt) -> speed PI on the motor's
electrical speed p Z w_l* -> q-current reference (limited to +-I_max) -> current PI
-> q voltage (limited to +-U_DC/sqrt(3)), applied one current period later (the
computation delay of a PWM drive). Both PIs use clamping anti-windup: the integrator
stops while the output is saturated in the direction of the error.

Position regulators and where their limits sit:

* parallel (Fig. 3): one P per side on its own error theta_i* - theta_i, each output
  limited to +-``position_output_limit``;
* cross-coupled (Fig. 4): one P on the mean (theta_1 + theta_2)/2, limited on the
  mean channel, and one P with its own gain Kpd on the half difference
  (theta_1 - theta_2)/2, limited on the difference channel; the difference output
  is added to side 1 and subtracted from side 2.

With equal gains and no limit active the two laws are the same linear map. Angles
are compared on the circle: the per-side errors are wrapped to (-pi, pi]; the
cross-coupled firmware first resolves the half difference nearest its reference
(so a zero-force reference dtheta* = pi is no wrap point) and then wraps the mean
error to (-pi, pi], so a phase step turns both sides the same way.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from drivers.protocol import Strategy
from virtual_hw.parameters import ActuatorConfig

TWO_PI = 2.0 * math.pi

# -- firmware parameter vector ----------------------------------------------------
FIRMWARE_PARAMETERS = (
    "current_kp", "current_ki", "speed_kp", "speed_ki", "position_kp", "difference_kp",
    "current_limit", "voltage_limit", "position_limit", "difference_limit",
    "over_current", "over_speed", "encoder_quantum", "encoder_stuck_us",
    "encoder_min_speed", "current_noise", "force_noise", "force_tau",
)
(K_CKP, K_CKI, K_SKP, K_SKI, K_PKP, K_DKP, K_IMAX, K_UMAX, K_PLIM, K_DLIM,
 K_ITRIP, K_WTRIP, K_QENC, K_STUCK_US, K_STUCK_W, K_INOISE, K_FNOISE, K_FTAU) = range(18)
N_FIRMWARE = len(FIRMWARE_PARAMETERS)

# -- controller state per side ------------------------------------------------------
CONTROLLER_STATES = (
    "current_integrator", "voltage_command", "speed_integrator", "current_reference",
    "load_speed_reference", "previous_motor_angle", "measured_speed", "measured_current",
    "encoder", "encoder_still_us", "encoder_at_last_check",
)
(C_IINT, C_UCMD, C_WINT, C_IREF, C_WREF, C_PHIPREV, C_WMEAS, C_IMEAS, C_ENC,
 C_STILL, C_ENCCHK) = range(11)
N_CONTROLLER = len(CONTROLLER_STATES)

STRATEGY_PARALLEL = int(Strategy.PARALLEL)
STRATEGY_CROSS_COUPLED = int(Strategy.CROSS_COUPLED)

FloatArray = npt.NDArray[np.float64]


def firmware_parameters(config: ActuatorConfig) -> FloatArray:
    """The firmware parameter vector, loop-gain defects applied."""
    p = config.parameters
    fw, d, s = p.firmware, config.defects, p.sensors
    out = np.zeros(N_FIRMWARE)
    out[K_CKP] = fw.current_kp * d.current_gain_scale
    out[K_CKI] = fw.current_ki * d.current_gain_scale
    out[K_SKP] = fw.speed_kp * d.speed_gain_scale
    out[K_SKI] = fw.speed_ki * d.speed_gain_scale
    out[K_PKP] = fw.position_kp * d.position_gain_scale
    out[K_DKP] = fw.difference_kp * d.difference_gain_scale
    out[K_IMAX] = fw.current_limit_a
    out[K_UMAX] = p.motor.voltage_limit_v
    out[K_PLIM] = fw.position_output_limit_rad_s
    out[K_DLIM] = fw.difference_output_limit_rad_s
    out[K_ITRIP] = fw.over_current_a
    out[K_WTRIP] = fw.over_speed_rpm * TWO_PI / 60.0
    out[K_QENC] = TWO_PI / 2**s.encoder_bits
    out[K_STUCK_US] = fw.encoder_stuck_time_s * 1e6
    out[K_STUCK_W] = fw.encoder_check_min_speed_rad_s
    out[K_INOISE] = s.current_noise_a
    out[K_FNOISE] = s.force_noise_n
    out[K_FTAU] = 1.0 / (TWO_PI * s.force_bandwidth_hz)
    return out


@njit(cache=True, inline="always")
def wrap_angle(x: float) -> float:
    """x wrapped to [-pi, pi)."""
    return x - TWO_PI * math.floor((x + math.pi) / TWO_PI)


@njit(cache=True, inline="always")
def clamp(x: float, limit: float) -> float:
    if x > limit:
        return limit
    if x < -limit:
        return -limit
    return x


@njit(cache=True, inline="always")
def pi_step(error: float, integrator: float, kp: float, ki_dt: float, limit: float
            ) -> tuple[float, float]:
    """PI with output limit and clamping anti-windup; returns (output, integrator)."""
    unclamped = kp * error + integrator
    if not ((unclamped > limit and error > 0.0) or (unclamped < -limit and error < 0.0)):
        integrator = integrator + ki_dt * error
    return clamp(kp * error + integrator, limit), integrator


@njit(cache=True, inline="always")
def quantise(angle: float, quantum: float) -> float:
    """Absolute encoder reading in [0, 2 pi): angle floored to its quantum."""
    wrapped = angle - TWO_PI * math.floor(angle / TWO_PI)
    return math.floor(wrapped / quantum) * quantum


@njit(cache=True, inline="always")
def position_parallel(theta_m_ref: float, e_ref: float, enc1: float, enc2: float,
                      kp1: float, kp2: float, limit: float) -> tuple[float, float]:
    """Fig. 3: per-side P on theta_i* - theta_i, limited per side (load rad/s)."""
    u1 = clamp(kp1 * wrap_angle(theta_m_ref + e_ref - enc1), limit)
    u2 = clamp(kp2 * wrap_angle(theta_m_ref - e_ref - enc2), limit)
    return u1, u2


@njit(cache=True, inline="always")
def position_cross_coupled(theta_m_ref: float, e_ref: float, enc1: float, enc2: float,
                           kp: float, kpd: float, limit: float, limit_d: float
                           ) -> tuple[float, float]:
    """Fig. 4: P on the mean and on the half difference, each limited on its channel."""
    diff_error = 0.5 * wrap_angle(2.0 * e_ref - (enc1 - enc2))
    e_measured = e_ref - diff_error
    mean_error = wrap_angle(theta_m_ref - (enc1 - e_measured))
    u_mean = clamp(kp * mean_error, limit)
    u_diff = clamp(kpd * diff_error, limit_d)
    return u_mean + u_diff, u_mean - u_diff
