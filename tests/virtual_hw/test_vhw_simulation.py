"""VirtualDrive: telemetry contract, determinism, identity, watchdog, faults, and the
nominal cross-coupled actuator against the Table 4 commands (direct on the model)."""

from __future__ import annotations

import numpy as np
import pytest
from vhw_drive_harness import DriveRun

from drivers.protocol import CommandResult, ControlRequest, DriveState, FaultBit, Strategy
from virtual_hw.errors import VirtualHwError
from virtual_hw.interface import DriveModel
from virtual_hw.simulation import VirtualDrive


def _run_in_blocks(block_us: int, seed: int = 0) -> np.ndarray:
    drive = VirtualDrive.from_file(seed=seed)
    drive.control(int(ControlRequest.ENABLE), 1)
    drive.command_force(600.0, 21.5, 30.0)
    forces = []
    while drive.time_us < 600_000:
        drive.heartbeat()
        forces.append(drive.advance(drive.time_us + block_us).force_n)
    return np.concatenate(forces)


def test_telemetry_is_deterministic_and_independent_of_block_size() -> None:
    a = _run_in_blocks(50_000)
    b = _run_in_blocks(20_000)
    assert a.shape == (600,)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, _run_in_blocks(50_000, seed=1))


def test_telemetry_grids_and_encoder_resolution() -> None:
    drive: DriveModel = VirtualDrive.from_file()
    drive.control(int(ControlRequest.ENABLE), 1)
    first = drive.advance(35_000)
    block = drive.advance(60_000)
    assert np.array_equal(first.fast_time_us, np.arange(1_000, 35_001, 1_000))
    assert np.array_equal(block.fast_time_us, np.arange(36_000, 60_001, 1_000))
    assert np.array_equal(block.slow_time_us, np.array([40_000, 50_000, 60_000]))
    assert np.array_equal(block.status_time_us, np.array([40_000, 60_000]))
    lsb = 360.0 / 2**14
    for position in (block.position1_deg, block.position2_deg):
        assert np.all((position >= 0.0) & (position < 360.0))
        assert np.allclose(position / lsb, np.round(position / lsb), atol=1e-9)
    assert block.state.tolist() == [int(DriveState.SPIN_UP)] * 2
    assert drive.advance(60_000).fast_time_us.shape == (0,)
    with pytest.raises(VirtualHwError, match="expected a drive time"):
        drive.advance(59_000)


def test_identity_names_strategy_and_parameter_hash() -> None:
    drive = VirtualDrive.from_file()
    ident = drive.identity
    assert ident.strategy is Strategy.CROSS_COUPLED
    assert ident.build_hash == drive.config.parameter_hash
    assert "cross-coupled" in ident.version_string
    assert f"{ident.build_hash:08x}" in ident.version_string
    other = VirtualDrive.from_file(overrides=["defects.extra_backlash2_rad=0.01"])
    assert other.identity.build_hash != ident.build_hash
    outcome = drive.control(int(ControlRequest.SELECT_STRATEGY), int(Strategy.PARALLEL))
    assert outcome.result is CommandResult.APPLIED
    assert drive.identity.strategy is Strategy.PARALLEL
    assert "parallel" in drive.identity.version_string


def test_watchdog_ramps_force_to_zero_and_latches() -> None:
    run = DriveRun()
    run.command(1000.0, 21.5, 0.0)
    run.until(2.0)
    assert run.drive.state is DriveState.RUNNING
    assert abs(run.fit(1.8, 2.0).amplitude_n - 1000.0) < 50.0
    run.heartbeats = False
    run.until(2.7)
    assert run.drive.fault_bits & FaultBit.WATCHDOG
    assert run.drive.state is DriveState.FAULT
    speeds = run.slow()[1]
    assert speeds[-1] > 1000.0  # still spinning down, so the zero force is the loops' doing
    t, force, _, _ = run.fast()
    late = (t > 2.55) & (t <= 2.7)
    assert np.abs(force[late]).max() < 60.0
    status = np.concatenate([b.fault_bits for b in run.blocks])
    assert status[-1] & FaultBit.WATCHDOG


@pytest.mark.parametrize(
    ("override", "bit"),
    [("firmware.over_current_a=5", FaultBit.OVER_CURRENT),
     ("firmware.over_speed_rpm=1000", FaultBit.OVER_SPEED)],
)
def test_loop_faults_latch_through_the_supervisor(override: str, bit: FaultBit) -> None:
    run = DriveRun(overrides=[override])
    run.until(1.0)
    assert run.drive.fault_bits & bit
    assert run.drive.state is DriveState.FAULT
    nominal = DriveRun()
    nominal.until(1.0)
    assert nominal.drive.fault_bits == 0


def test_nominal_cross_coupled_meets_table_4_steps() -> None:
    run = DriveRun(Strategy.CROSS_COUPLED)
    run.command(800.0, 21.5, 0.0)
    run.until(2.0)
    t_amp = run.command(1100.0, 21.5, 0.0)  # 300 N amplitude step
    run.until(3.5)
    t_freq = run.command(1100.0, 22.5, 0.0)  # 1 Hz frequency step
    run.until(5.0)
    t_phase = run.command(1100.0, 22.5, 180.0)  # 180 deg phase step
    run.until(6.5)
    for t_cmd in (t_amp, t_freq, t_phase):
        assert run.settling_time(t_cmd, t_cmd + 1.5, 1100.0) <= 0.5
        steady = run.fit(t_cmd + 1.0, t_cmd + 1.5)
        assert abs(steady.amplitude_n - 1100.0) <= 0.05 * 1100.0
        assert abs(steady.phase_error_deg) <= 0.05 * 180.0
        # frequency error from the phase drift between two steady windows
        drift = run.fit(t_cmd + 1.3, t_cmd + 1.5).phase_error_deg - run.fit(
            t_cmd + 0.8, t_cmd + 1.0).phase_error_deg
        frequency = 21.5 if t_cmd < t_freq else 22.5
        assert abs(drift / 360.0 / 0.5) <= 1e-3 * frequency


@pytest.mark.parametrize("frequency_hz", [19.0, 23.0])
def test_nominal_cross_coupled_across_the_band(frequency_hz: float) -> None:
    run = DriveRun(Strategy.CROSS_COUPLED)
    amplitude = 0.6 * run.drive.config.command_limits.max_amplitude_n(frequency_hz)
    run.command(amplitude, frequency_hz, 90.0)
    run.until(2.5)
    fit = run.fit(1.9, 2.5)
    assert abs(fit.amplitude_n - amplitude) <= 0.05 * amplitude
    assert abs(fit.phase_error_deg) <= 0.05 * 180.0
    assert run.drive.fault_bits == 0
