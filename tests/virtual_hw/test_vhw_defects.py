"""Each injectable defect changes the behaviour it names (compared with the nominal drive)."""

from __future__ import annotations

import numpy as np
import pytest
from vhw_drive_harness import DriveRun

from drivers.protocol import DriveState, FaultBit
from virtual_hw.parameters import load_config


def _steady(overrides: list[str], amplitude: float = 800.0) -> DriveRun:
    run = DriveRun(overrides=overrides)
    run.command(amplitude, 21.5, 0.0)
    run.until(2.3)
    return run


def _spin_up_current_ratio(overrides: list[str]) -> float:
    run = DriveRun(overrides=overrides)
    run.command(800.0, 21.5, 0.0)
    run.until(0.9)
    i1 = np.concatenate([b.current1_a for b in run.blocks])[20:80]
    i2 = np.concatenate([b.current2_a for b in run.blocks])[20:80]
    return float(np.mean(np.abs(i2)) / np.mean(np.abs(i1)))


def test_side_to_side_mismatch_makes_side_2_need_more_current() -> None:
    nominal = _spin_up_current_ratio([])
    assert abs(nominal - 1.0) < 0.2
    assert _spin_up_current_ratio(["defects.side2_inertia_scale=3"]) > 2.0 * nominal
    assert _spin_up_current_ratio(["defects.side2_torque_constant_scale=0.7"]) > 1.3 * nominal


def test_extra_backlash_widens_the_position_difference_error() -> None:
    nominal = np.ptp(_steady([]).position_difference_error(1.8, 2.3))
    worn = np.ptp(_steady(["defects.extra_backlash2_rad=0.03"]).position_difference_error(1.8, 2.3))
    assert worn > 2.5 * nominal


@pytest.mark.parametrize(("override", "factor"), [
    ("defects.current_gain_scale=0.03", 3.0),
    ("defects.speed_gain_scale=0.2", 1.5),
])
def test_inner_loop_gain_errors_desynchronise_the_speeds(override: str, factor: float) -> None:
    nominal = np.ptp(_steady([]).speed_difference_rpm(1.8, 2.3))
    assert np.ptp(_steady([override]).speed_difference_rpm(1.8, 2.3)) > factor * nominal


def _settling(overrides: list[str], amplitude: float, phase: float) -> float:
    run = DriveRun(overrides=overrides)
    run.command(800.0, 21.5, 0.0)
    run.until(1.8)
    t_cmd = run.command(amplitude, 21.5, phase)
    run.until(2.8)
    return run.settling_time(t_cmd, 2.8, amplitude)


def test_position_gain_error_slows_the_phase_step() -> None:
    nominal = _settling([], 800.0, 180.0)
    assert _settling(["defects.position_gain_scale=0.05"], 800.0, 180.0) > nominal + 0.1


def test_difference_gain_error_slows_the_amplitude_step() -> None:
    nominal = _settling([], 1100.0, 0.0)
    assert _settling(["defects.difference_gain_scale=0.05"], 1100.0, 0.0) > nominal + 0.1


def test_frequency_scaling_error_shifts_the_output_frequency() -> None:
    run = _steady(["defects.frequency_scale_error=0.01"])
    drift_deg = run.fit(2.1, 2.2).phase_error_deg - run.fit(1.9, 2.0).phase_error_deg
    drift_deg = (drift_deg + 180.0) % 360.0 - 180.0
    expected = 0.01 * 21.5 * 360.0 * 0.2  # extra cycles over 0.2 s, in degrees
    assert abs(drift_deg - expected) < 0.1 * expected


def test_phase_offset_shifts_the_output_phase() -> None:
    nominal = _steady([]).fit(1.8, 2.3).phase_error_deg
    shifted = _steady(["defects.phase_offset_deg=30"]).fit(1.8, 2.3).phase_error_deg
    assert abs(shifted - nominal - 30.0) < 2.0


def test_slow_command_slew_delays_the_amplitude() -> None:
    assert _settling([], 1100.0, 0.0) <= 0.5
    run = DriveRun(overrides=["defects.amplitude_slew_n_per_s=100"])
    run.command(1100.0, 21.5, 0.0)
    run.until(2.0)
    fit = run.fit(1.8, 2.0)  # 100 N/s: ~190 N by then
    assert 100.0 < fit.amplitude_n < 300.0


def test_stuck_encoder_freezes_its_reading_and_latches_a_fault() -> None:
    run = DriveRun(overrides=["defects.stuck_encoder_side=2", "defects.stuck_encoder_from_s=1.5"])
    run.command(800.0, 21.5, 0.0)
    run.until(1.8)
    t, _, p1, p2 = run.fast()
    after = t >= 1.5
    assert np.ptp(p2[after]) == 0.0
    assert np.ptp(p1[after]) > 1.0
    assert run.drive.fault_bits & FaultBit.ENCODER
    assert run.drive.state is DriveState.FAULT
    assert _steady([]).drive.fault_bits == 0


def test_link_defects_are_handed_to_the_node() -> None:
    config = load_config(overrides=["defects.corrupt_every_n=5", "defects.stop_answering_at_s=3"])
    assert config.link_defects.corrupt_every_n == 5
    assert config.link_defects.stop_answering_at_s == 3.0
