"""The block kernel: firmware loops and plant of both sides over many fixed steps.

One call of :func:`run_block` advances the drive by ``n_steps`` integration steps
(a whole telemetry block: never one Python call per step). At each step time t
(integer microseconds) the firmware tasks due at t run first, fastest last, in
the order of an interrupt chain: position (every ``position_period_us``, with the
reference of the next entry of the ``ref_*`` arrays), speed, current; then both
sides' plants advance by dt and the force sensor filter follows. Telemetry is
sampled at the step ends that fall on the 1 ms / 10 ms grid.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from drivers.protocol import FaultBit
from virtual_hw.loops import (
    C_ENC,
    C_ENCCHK,
    C_IINT,
    C_IMEAS,
    C_IREF,
    C_PHIPREV,
    C_STILL,
    C_UCMD,
    C_WINT,
    C_WMEAS,
    C_WREF,
    K_CKI,
    K_CKP,
    K_DKP,
    K_DLIM,
    K_FNOISE,
    K_FTAU,
    K_IMAX,
    K_INOISE,
    K_ITRIP,
    K_PKP,
    K_PLIM,
    K_QENC,
    K_SKI,
    K_SKP,
    K_STUCK_US,
    K_STUCK_W,
    K_UMAX,
    K_WTRIP,
    STRATEGY_CROSS_COUPLED,
    pi_step,
    position_cross_coupled,
    position_parallel,
    quantise,
)
from virtual_hw.plant import (
    P_L,
    P_POLES,
    P_R,
    P_Z,
    X_I,
    X_PHIM,
    X_THL,
    X_U,
    X_WL,
    X_WM,
    side_step,
)

# -- global (both sides) state ---------------------------------------------------
GLOBAL_STATES = ("force_sensor", "loops_enabled", "true_force")
G_FORCE, G_ENABLED, G_TRUE_FORCE = range(3)
N_GLOBAL = len(GLOBAL_STATES)

FAST_COLUMNS = ("force_n", "position1_rad", "position2_rad")
SLOW_COLUMNS = ("speed1_rad_s", "speed2_rad_s", "current1_a", "current2_a")

OVER_CURRENT = int(FaultBit.OVER_CURRENT)
OVER_SPEED = int(FaultBit.OVER_SPEED)
ENCODER = int(FaultBit.ENCODER)

FloatArray = npt.NDArray[np.float64]


@njit(cache=True, inline="always")
def _read_encoder(ctrl: FloatArray, side: int, angle: float, quantum: float, t: int,
                  stuck_side: int, stuck_from_us: int) -> float:
    if not (stuck_side == side + 1 and t >= stuck_from_us):
        ctrl[side, C_ENC] = quantise(angle, quantum)
    return ctrl[side, C_ENC]


@njit(cache=True)
def run_block(plant: FloatArray, ctrl: FloatArray, glob: FloatArray, sp: FloatArray,
              fw: FloatArray, strategy: int, t0_us: int, n_steps: int, dt_us: int,
              current_period_us: int, speed_period_us: int, position_period_us: int,
              ref_theta: FloatArray, ref_e: FloatArray, ref_de: FloatArray,
              ref_w: FloatArray, ref_enabled: npt.NDArray[np.bool_],
              current_noise: FloatArray, force_noise: FloatArray,
              stuck_side: int, stuck_from_us: int,
              fast_out: FloatArray, slow_out: FloatArray) -> int:
    """Advance ``n_steps`` steps from drive time ``t0_us``; return the fault bits found.

    ``ref_*`` hold one entry per position-loop time in [t0, t0 + n_steps dt);
    ``current_noise`` (n_steps, 2) and ``force_noise`` (one per fast sample) are
    standard normal draws; ``fast_out``/``slow_out`` get one row per 1 ms / 10 ms
    sample in (t0, t0 + n_steps dt] (columns FAST_COLUMNS / SLOW_COLUMNS).
    """
    dt = dt_us * 1e-6
    decay = np.empty(2)
    for s in range(2):
        decay[s] = math.exp(-sp[s, P_R] * dt / sp[s, P_L])
    force_gain = 1.0 - math.exp(-dt / fw[K_FTAU])
    quantum = fw[K_QENC]
    t_pos = position_period_us * 1e-6
    t_spd = speed_period_us * 1e-6
    t_cur = current_period_us * 1e-6
    n_pos = position_period_us // dt_us
    n_spd = speed_period_us // dt_us
    n_cur = current_period_us // dt_us
    n_fast = 1000 // dt_us
    n_slow = 10000 // dt_us
    # steps until the next task (0: due at the first step)
    c_pos = ((position_period_us - t0_us % position_period_us) % position_period_us) // dt_us
    c_spd = ((speed_period_us - t0_us % speed_period_us) % speed_period_us) // dt_us
    c_cur = ((current_period_us - t0_us % current_period_us) % current_period_us) // dt_us
    c_fast = (1000 - t0_us % 1000) // dt_us - 1
    c_slow = (10000 - t0_us % 10000) // dt_us - 1
    enabled = glob[G_ENABLED] > 0.5
    faults = 0
    tick = 0
    i_fast = 0
    i_slow = 0
    kp1 = fw[K_PKP]
    cross = strategy == STRATEGY_CROSS_COUPLED
    force = glob[G_FORCE]
    true_force = glob[G_TRUE_FORCE]
    for k in range(n_steps):
        t = t0_us + k * dt_us
        if c_pos == 0:  # -- position loop -----------------------------------
            c_pos = n_pos
            enabled = ref_enabled[tick]
            enc1 = _read_encoder(ctrl, 0, plant[0, X_THL], quantum, t, stuck_side, stuck_from_us)
            enc2 = _read_encoder(ctrl, 1, plant[1, X_THL], quantum, t, stuck_side, stuck_from_us)
            if enabled:
                if cross:
                    u1, u2 = position_cross_coupled(ref_theta[tick], ref_e[tick], enc1, enc2,
                                                    kp1, fw[K_DKP], fw[K_PLIM], fw[K_DLIM])
                else:
                    u1, u2 = position_parallel(ref_theta[tick], ref_e[tick], enc1, enc2,
                                               kp1, kp1, fw[K_PLIM])
                ctrl[0, C_WREF] = ref_w[tick] + ref_de[tick] + u1
                ctrl[1, C_WREF] = ref_w[tick] - ref_de[tick] + u2
            for s in range(2):
                enc = ctrl[s, C_ENC]
                if enabled and abs(ctrl[s, C_WMEAS]) > fw[K_STUCK_W] and enc == ctrl[s, C_ENCCHK]:
                    ctrl[s, C_STILL] += t_pos * 1e6
                    if ctrl[s, C_STILL] >= fw[K_STUCK_US]:
                        faults |= ENCODER
                else:
                    ctrl[s, C_STILL] = 0.0
                ctrl[s, C_ENCCHK] = enc
                if not enabled:
                    ctrl[s, C_WREF] = 0.0
                    ctrl[s, C_WINT] = 0.0
                    ctrl[s, C_IREF] = 0.0
                    ctrl[s, C_IINT] = 0.0
                    ctrl[s, C_UCMD] = 0.0
            tick += 1
        c_pos -= 1
        if c_spd == 0:  # -- speed loop (electrical speed) -------------------
            c_spd = n_spd
            for s in range(2):
                w = (plant[s, X_PHIM] - ctrl[s, C_PHIPREV]) / t_spd
                ctrl[s, C_PHIPREV] = plant[s, X_PHIM]
                ctrl[s, C_WMEAS] = w
                if abs(w) > fw[K_WTRIP]:
                    faults |= OVER_SPEED
                if enabled:
                    poles = sp[s, P_POLES]
                    err = poles * (sp[s, P_Z] * ctrl[s, C_WREF] - w)
                    ctrl[s, C_IREF], ctrl[s, C_WINT] = pi_step(
                        err, ctrl[s, C_WINT], fw[K_SKP], fw[K_SKI] * t_spd, fw[K_IMAX])
        c_spd -= 1
        if c_cur == 0:  # -- current loop; voltage applied one period later ---
            c_cur = n_cur
            for s in range(2):
                i_meas = plant[s, X_I] + fw[K_INOISE] * current_noise[k, s]
                ctrl[s, C_IMEAS] = i_meas
                if abs(i_meas) > fw[K_ITRIP]:
                    faults |= OVER_CURRENT
                plant[s, X_U] = ctrl[s, C_UCMD]
                if enabled:
                    ctrl[s, C_UCMD], ctrl[s, C_IINT] = pi_step(
                        ctrl[s, C_IREF] - i_meas, ctrl[s, C_IINT], fw[K_CKP],
                        fw[K_CKI] * t_cur, fw[K_UMAX])
        c_cur -= 1
        # -- plant ----------------------------------------------------------
        true_force = 0.0
        for s in range(2):
            (plant[s, X_I], plant[s, X_WM], plant[s, X_PHIM], plant[s, X_WL], plant[s, X_THL],
             f) = side_step(plant[s, X_I], plant[s, X_WM], plant[s, X_PHIM], plant[s, X_WL],
                            plant[s, X_THL], plant[s, X_U], enabled, sp[s], dt, decay[s])
            true_force += f
        force += (true_force - force) * force_gain
        # -- telemetry at the end of the step --------------------------------
        t_end = t + dt_us
        if c_fast == 0:
            c_fast = n_fast
            fast_out[i_fast, 0] = force + fw[K_FNOISE] * force_noise[i_fast]
            fast_out[i_fast, 1] = _read_encoder(ctrl, 0, plant[0, X_THL], quantum, t_end,
                                                stuck_side, stuck_from_us)
            fast_out[i_fast, 2] = _read_encoder(ctrl, 1, plant[1, X_THL], quantum, t_end,
                                                stuck_side, stuck_from_us)
            i_fast += 1
        c_fast -= 1
        if c_slow == 0:
            c_slow = n_slow
            slow_out[i_slow, 0] = ctrl[0, C_WMEAS]
            slow_out[i_slow, 1] = ctrl[1, C_WMEAS]
            slow_out[i_slow, 2] = ctrl[0, C_IMEAS]
            slow_out[i_slow, 3] = ctrl[1, C_IMEAS]
            i_slow += 1
        c_slow -= 1
    glob[G_FORCE] = force
    glob[G_ENABLED] = 1.0 if enabled else 0.0
    glob[G_TRUE_FORCE] = true_force
    return faults
