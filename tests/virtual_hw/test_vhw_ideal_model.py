"""The ideal drive: loads on their references, force by eqs. (1)-(2), telemetry grids."""

from __future__ import annotations

import math

import numpy as np

from drivers.protocol import ControlRequest, DriveState
from virtual_hw.ideal_model import build_ideal_drive
from virtual_hw.supervisor import reference_phase_rad


def test_advance_gives_the_telemetry_grids() -> None:
    model = build_ideal_drive()
    block = model.advance(45_500)
    assert block.fast_time_us.tolist() == list(range(1_000, 45_001, 1_000))
    assert block.slow_time_us.tolist() == [10_000, 20_000, 30_000, 40_000]
    assert block.status_time_us.tolist() == [20_000, 40_000]
    assert model.time_us == 45_500
    nxt = model.advance(50_000)
    assert nxt.fast_time_us.tolist() == [46_000, 47_000, 48_000, 49_000, 50_000]
    assert np.all(block.state == DriveState.DISABLED)
    assert np.allclose(block.force_n, 0.0, atol=1e-9)
    assert np.allclose(block.position1_deg, 90.0, atol=0.01)  # at rest: theta_m = 0, e = pi/2
    assert np.allclose(block.position2_deg, 270.0, atol=0.01)


def test_running_force_and_speeds() -> None:
    model = build_ideal_drive()
    model.command_force(600.0, 22.0, 120.0)
    model.control(int(ControlRequest.ENABLE), 1)
    blocks = []
    for k in range(1, 41):
        model.heartbeat()
        blocks.append(model.advance(k * 50_000))
    last = blocks[-1]
    assert np.all(last.state == DriveState.RUNNING)
    t = last.fast_time_us
    psi = reference_phase_rad(t, [0], [22.0])
    assert np.max(np.abs(last.force_n - 600.0 * np.cos(psi + math.radians(120.0)))) < 1e-6
    rpm = 22.0 * 60.0 * 3.0  # load speed times the ideal gear ratio
    assert np.allclose(last.speed1_rpm, rpm) and np.allclose(last.speed2_rpm, rpm)
    assert np.all(last.current1_a > 0.0)


def test_seeded_noise_is_reproducible() -> None:
    a = build_ideal_drive(force_noise_n=2.0, seed=7).advance(100_000).force_n
    b = build_ideal_drive(force_noise_n=2.0, seed=7).advance(100_000).force_n
    c = build_ideal_drive(force_noise_n=2.0, seed=8).advance(100_000).force_n
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert 1.0 < float(np.std(a)) < 3.0
