"""Grants to drive times that are not multiples of the plant's step (lockstep "run until
tick N" of any microsecond): drive time is exactly the granted time, commands in between
apply at that time, and the telemetry does not depend on where time was cut."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from drivers.client import DriveClient
from drivers.protocol import CommandResult, ControlRequest, DriveState, FaultBit, Strategy
from virtual_hw.embedded import EmbeddedActuator, start_embedded
from virtual_hw.interface import TelemetryBlock
from virtual_hw.simulation import VirtualDrive

# Drive times that are not multiples of the nominal 50 us plant step (nominal.toml
# simulation.step_us): one microsecond past a step, a 0.123456 s window, and another.
ODD_TIMES_US = (50_001, 123_456, 200_037)


def _concat(blocks: list[TelemetryBlock], name: str) -> np.ndarray:
    return np.concatenate([getattr(b, name) for b in blocks])


FIELDS = ("fast_time_us", "force_n", "position1_deg", "position2_deg", "slow_time_us",
          "speed1_rpm", "speed2_rpm", "current1_a", "current2_a", "status_time_us", "state",
          "fault_bits")


def _scripted(stops_us: list[int], commands: dict[int, tuple[float, float, float]],
              heartbeat_at_every_stop: bool = True) -> tuple[VirtualDrive, list[TelemetryBlock]]:
    """Enable at 0, advance through ``stops_us``; at a stop in ``commands`` send that
    ForceCommand (after a heartbeat), as the node does between grants."""
    drive = VirtualDrive.from_file(seed=5)
    assert drive.control(int(ControlRequest.ENABLE), int(Strategy.CROSS_COUPLED)).result == 0
    blocks = []
    for stop in stops_us:
        blocks.append(drive.advance(stop))
        assert drive.time_us == stop
        if heartbeat_at_every_stop:
            drive.heartbeat()
        if stop in commands:
            outcome = drive.command_force(*commands[stop])
            assert outcome.result is CommandResult.APPLIED
            assert outcome.applied_time_us == stop
    return drive, blocks


def test_heartbeat_and_command_after_an_unaligned_advance_then_advance_again() -> None:
    drive = VirtualDrive.from_file()
    drive.control(int(ControlRequest.ENABLE), int(Strategy.CROSS_COUPLED))
    for odd in ODD_TIMES_US:
        block = drive.advance(odd)
        assert drive.time_us == odd
        # every position tick (500 us nominal) before the drive time is planned already
        assert drive.supervisor.time_us == (odd - 1) // 500 * 500
        drive.heartbeat()
        outcome = drive.command_force(300.0, 21.5, 0.0)
        assert outcome.applied_time_us == odd
        assert block.status_time_us.size == 0 or block.status_time_us[-1] <= odd
    block = drive.advance(300_000)  # raised SupervisorTimeError before the fix
    assert drive.time_us == 300_000
    assert block.fast_time_us[0] == 200_038 // 1000 * 1000 + 1000
    assert block.fast_time_us[-1] == 300_000
    assert drive.state in (DriveState.SPIN_UP, DriveState.RUNNING)


def test_unaligned_cuts_give_the_same_telemetry_as_aligned_ones() -> None:
    """Commands at aligned times: cutting the advances anywhere else changes nothing."""
    commands = {100_000: (300.0, 21.5, 0.0), 400_000: (600.0, 22.0, 180.0)}
    aligned = [50_000 * k for k in range(1, 17)]
    odd = sorted(set(aligned) | {33_333, 100_001, 100_049, 123_450, 400_007, 777_777})
    _, reference = _scripted(aligned, commands)
    drive, cut = _scripted(odd, commands)
    for name in FIELDS:
        np.testing.assert_array_equal(_concat(cut, name), _concat(reference, name), err_msg=name)
    assert drive.time_us == 800_000


def test_a_command_at_an_unaligned_time_depends_only_on_that_time() -> None:
    """A command at 100_020 us lies between the 100_000 and 100_500 us position ticks:
    the tick before it is planned before the command, whatever the cuts were; the
    telemetry is the same however the time up to and after it is cut."""
    command = {100_020: (600.0, 21.5, 90.0)}
    # heartbeats at every stop: stops at most 200 ms apart (watchdog 250 ms)
    drive, one = _scripted([100_020, 300_000, 400_000], command)
    _, aligned_first = _scripted([100_000, 100_020, 300_000, 400_000], command)
    _, many = _scripted([60_000, 100_001, 100_020, 100_049, 250_000, 300_000, 400_000],
                        command)
    _, never = _scripted([100_020, 300_000, 400_000], {})
    for name in FIELDS:
        np.testing.assert_array_equal(_concat(aligned_first, name), _concat(one, name),
                                      err_msg=name)
        np.testing.assert_array_equal(_concat(many, name), _concat(one, name), err_msg=name)
    assert not np.array_equal(_concat(one, "force_n"), _concat(never, "force_n"))
    assert drive.supervisor.set_point.amplitude_n == pytest.approx(600.0, abs=1e-9)


def test_unaligned_fault_latches_and_statuses_stay_within_the_block() -> None:
    drive, blocks = _scripted(list(range(40_013, 900_000, 40_013)), {},
                              heartbeat_at_every_stop=False)
    status = _concat(blocks, "status_time_us")
    np.testing.assert_array_equal(status, np.arange(20_000, drive.time_us + 1, 20_000))
    assert drive.state is DriveState.FAULT  # watchdog (no heartbeats) expired
    state = _concat(blocks, "state")
    assert state[-1] == int(DriveState.FAULT)


def test_loop_fault_found_in_a_block_that_ends_between_steps() -> None:
    """The fault is latched at the block's last whole step, before the carried tick
    of the partial step is planned; the following grant and heartbeat still work."""
    drive = VirtualDrive.from_file(overrides=["firmware.over_current_a=5"])
    drive.control(int(ControlRequest.ENABLE), int(Strategy.CROSS_COUPLED))
    stop = 0
    while stop < 1_000_000:
        stop += 50_037
        drive.heartbeat()
        drive.advance(stop)
        assert drive.supervisor.time_us <= drive.time_us == stop
    assert drive.fault_bits & FaultBit.OVER_CURRENT
    assert drive.state is DriveState.FAULT


@pytest.fixture
def embedded_virtual_drive() -> Iterator[EmbeddedActuator]:
    actuator = start_embedded(lambda: VirtualDrive.from_file(seed=2), interface="inprocess")
    yield actuator
    actuator.stop()


def test_lockstep_node_grants_to_unaligned_times(embedded_virtual_drive: EmbeddedActuator) -> None:
    bus = embedded_virtual_drive.open_bus()
    try:
        # the next grant is a heartbeat at the unaligned drive time: the node's path
        with DriveClient(bus, clock="lockstep", telemetry_timeout_s=2.0) as client:
            client.enable()
            assert client.advance_until(123_456) == 123_456
            ack = client.set_force(300.0, 21.5, 0.0)
            assert ack.applied_time_us == 123_456
            assert client.advance_until(250_037) == 250_037
            ack = client.set_force(400.0, 21.5, 0.0)
            assert ack.applied_time_us == 250_037
            assert client.advance_until(400_000) == 400_000
            assert embedded_virtual_drive.model.time_us == 400_000
            status = client.status
            assert status is not None and status.state != DriveState.FAULT
    finally:
        bus.shutdown()
