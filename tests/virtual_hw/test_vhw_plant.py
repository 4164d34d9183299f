"""Physics of the plant: eq. (30) dead zone, eq. (23) gravity, the eccentric force, and
steady-state force amplitude of the closed loop against 4 m w^2 r cos(dtheta/2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from vhw_drive_harness import DriveRun

from drivers.protocol import Strategy
from virtual_hw.parameters import load_config
from virtual_hw.plant import (
    P_ALPHA,
    P_BL,
    P_BM,
    P_CL,
    P_CM,
    P_JL,
    P_MGR,
    P_MR,
    mesh_torque,
    side_parameters,
    side_step,
)


def test_mesh_torque_is_the_dead_zone_of_eq_30() -> None:
    alpha, k = 0.004, 1000.0
    assert mesh_torque(0.0039, 0.0, alpha, k, 0.0) == 0.0
    assert mesh_torque(-0.0039, 5.0, alpha, k, 1.0) == 0.0
    assert math.isclose(mesh_torque(0.005, 0.0, alpha, k, 0.0), k * 0.001)
    assert math.isclose(mesh_torque(-0.005, 0.0, alpha, k, 0.0), -k * 0.001)
    # contact damping never makes the contact pull
    assert mesh_torque(0.0041, -100.0, alpha, k, 1.0) == 0.0


def _free_load_parameters() -> np.ndarray:
    """Side-1 parameters with the load decoupled (huge gap) and no friction."""
    p = side_parameters(load_config())[0].copy()
    p[P_ALPHA] = 100.0
    p[P_BL] = p[P_BM] = p[P_CL] = p[P_CM] = 0.0
    return p


def test_gravity_drives_descending_masses_and_force_has_both_terms() -> None:
    p = _free_load_parameters()
    dt = 1e-5
    theta, w = math.pi / 3, 100.0  # masses descending
    out = side_step(0.0, 0.0, 0.0, w, theta, math.cos(theta), math.sin(theta), 0.0, False, p,
                    dt, 1.0)
    alpha = 2 * p[P_MGR] * math.sin(theta) / p[P_JL]  # eq. (23) torque / J_l
    assert out[3] > w  # accelerated
    assert math.isclose((out[3] - w) / dt, alpha, rel_tol=1e-9)
    expected = 2 * p[P_MR] * (w * w * math.cos(theta) + alpha * math.sin(theta))
    assert math.isclose(out[7], expected, rel_tol=1e-12)
    # rising masses (theta in (pi, 2 pi)) are braked
    theta = 4.0
    out = side_step(0.0, 0.0, 0.0, w, theta, math.cos(theta), math.sin(theta), 0.0, False, p,
                    dt, 1.0)
    assert out[3] < w


def test_carried_cos_sin_track_the_angle() -> None:
    p = _free_load_parameters()
    state = (0.0, 0.0, 0.0, 140.0, 0.3, math.cos(0.3), math.sin(0.3))
    for _ in range(200):
        out = side_step(*state, 0.0, False, p, 5e-5, 1.0)
        state = out[:7]
    th, c, s = state[4], state[5], state[6]
    assert abs(c - math.cos(th)) < 1e-11 and abs(s - math.sin(th)) < 1e-11


@pytest.mark.parametrize("amplitude_n", [300.0, 800.0, 1300.0])
def test_steady_amplitude_is_4_m_w2_r_cos_half_dtheta(amplitude_n: float) -> None:
    run = DriveRun(Strategy.CROSS_COUPLED)
    run.command(amplitude_n, 21.5, 0.0)
    run.until(2.5)
    fit = run.fit(1.7, 2.5)
    _, dtheta = run.reference(np.array([2.0]))
    moment = run.drive.config.parameters.load.eccentric_moment_kg_m
    expected = 4 * moment * (2 * math.pi * 21.5) ** 2 * math.cos(dtheta[0] / 2)
    assert math.isclose(expected, amplitude_n, rel_tol=1e-9)  # eq. (6) inverts eq. (3)
    assert abs(fit.amplitude_n - expected) <= 0.01 * expected


@pytest.mark.parametrize("strategy", [Strategy.CROSS_COUPLED, Strategy.PARALLEL])
def test_force_is_near_zero_at_dtheta_pi(strategy: Strategy) -> None:
    run = DriveRun(strategy)
    run.command(0.0, 21.5, 0.0)
    run.until(2.5)
    f_max = run.drive.config.command_limits.max_amplitude_n(21.5)
    assert run.fit(1.7, 2.5).amplitude_n < 0.01 * f_max


def test_halving_the_step_changes_steady_amplitude_by_less_than_0_1_percent() -> None:
    amplitudes = []
    for step_us in (50, 25):
        run = DriveRun(overrides=[f"simulation.step_us={step_us}"])
        run.command(800.0, 21.5, 0.0)
        run.until(2.8)
        amplitudes.append(run.fit(1.8, 2.8).amplitude_n)
    assert abs(amplitudes[0] - amplitudes[1]) < 1e-3 * amplitudes[1]
