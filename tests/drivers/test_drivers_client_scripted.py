"""DriveClient against a scripted drive on python-can's virtual bus (see conftest.py)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import can
import numpy as np
import pytest

from drivers.client import PROGRESS_INTERVAL_S, DriveClient
from drivers.errors import CommandInvalid, CommandRejected, DriveFault, TelemetryTimeout
from drivers.protocol import CommandKind, CommandResult, DriveState, Strategy

DriveFactory = Callable[..., Any]  # tests/drivers/conftest.py ScriptedDrive factory


class FrameLog(can.Listener):
    """Collects what a DriveClient hands its listeners."""

    def __init__(self) -> None:
        self.messages: list[can.Message] = []
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self.messages.append(msg)

    def ids(self, *, is_rx: bool) -> list[int]:
        with self._lock:
            return [m.arbitration_id for m in self.messages if m.is_rx == is_rx]


def test_lockstep_grants_slices_and_telemetry_lands_on_the_drive_timeline(
        client_bus: can.BusABC, scripted_drive: DriveFactory) -> None:
    drive = scripted_drive(clock="lockstep")
    with DriveClient(client_bus, clock="lockstep", grant_step_us=50_000) as client:
        reached = client.advance_until(175_000)
        grants = [int(s["GrantUntil"]) for n, s in drive.received if n == "TimeGrant"]
        snap = client.telemetry()
    assert reached == 175_000
    assert grants == [50_000, 100_000, 150_000, 175_000]
    np.testing.assert_array_equal(snap.force.time_us, np.arange(1_000, 175_001, 1_000))
    np.testing.assert_array_equal(snap.positions.time_us, snap.force.time_us)
    np.testing.assert_array_equal(snap.speeds.time_us, np.arange(10_000, 170_001, 10_000))
    np.testing.assert_array_equal(snap.currents.time_us, snap.speeds.time_us)
    assert set(np.arange(20_000, 160_001, 20_000)) <= set(snap.status.time_us.tolist())
    np.testing.assert_allclose(snap.speeds.speed1_rpm, 1290.0, atol=0.25)
    np.testing.assert_allclose(snap.positions.position1_deg,
                               (snap.force.time_us / 1000 * 0.5) % 359.0, atol=0.006)


def test_commands_are_acknowledged_with_the_applied_drive_time(
        client_bus: can.BusABC, scripted_drive: DriveFactory) -> None:
    drive = scripted_drive(clock="lockstep")
    with DriveClient(client_bus, clock="lockstep") as client:
        client.advance_until(40_000)
        enable = client.enable()
        sequence = client.command_force(300.0, 21.5, 90.0)
        ack = client.wait_ack(sequence)
        strategy_ack = client.select_strategy(Strategy.CROSS_COUPLED)
        client.advance_until(100_000)
        status = client.status
    assert enable.kind == CommandKind.CONTROL and enable.result == CommandResult.APPLIED
    assert ack.sequence == sequence == enable.sequence + 1
    assert ack.kind == CommandKind.FORCE and ack.applied
    assert ack.applied_time_us == 40_000
    assert strategy_ack.sequence == sequence + 1
    assert (drive.amplitude_n, drive.frequency_hz, drive.phase_deg) == pytest.approx(
        (300.0, 21.5, 90.0), abs=1e-6)
    assert status is not None and status.state == DriveState.RUNNING
    assert status.strategy == Strategy.CROSS_COUPLED
    assert status.last_sequence == strategy_ack.sequence


def test_forced_sine_telemetry_matches_the_command(
        client_bus: can.BusABC, scripted_drive: DriveFactory) -> None:
    scripted_drive(clock="lockstep")
    with DriveClient(client_bus, clock="lockstep") as client:
        client.set_force(250.0, 20.0, 30.0)
        client.advance_until(200_000)
        snap = client.telemetry()
    expected = 250.0 * np.cos(2 * np.pi * 20.0 * snap.force.time_us * 1e-6 + math.radians(30))
    np.testing.assert_allclose(snap.force.force_n, expected, atol=0.051)


def test_refused_command_raises_with_reason_and_code(
        client_bus: can.BusABC, scripted_drive: DriveFactory) -> None:
    def refuse_force(name: str, signals: Mapping[str, float]) -> CommandResult:
        if name == "ForceCommand":
            return CommandResult.NOT_ALLOWED_IN_STATE
        return CommandResult.APPLIED

    scripted_drive(clock="lockstep", decide=refuse_force)
    with DriveClient(client_bus, clock="lockstep") as client:
        sequence = client.command_force(100.0, 21.5, 0.0)
        with pytest.raises(CommandRejected) as info:
            client.wait_ack(sequence)
        ack = client.wait_ack(sequence, check=False)
    assert info.value.reason == "NOT_ALLOWED_IN_STATE"
    assert info.value.code == int(CommandResult.NOT_ALLOWED_IN_STATE)
    assert "NOT_ALLOWED_IN_STATE" in str(info.value) and "100 N" in str(info.value)
    assert ack.result == CommandResult.NOT_ALLOWED_IN_STATE


@pytest.mark.parametrize(
    ("amplitude", "frequency", "phase", "fragment"),
    [
        (100.0, 18.9, 0.0, "frequency: expected 19..23 Hz (working band), but got 18.9 Hz"),
        (1500.0, 21.5, 0.0, "N (4 m w^2 r at 21.5 Hz), but got 1500 N"),
        (100.0, 21.5, 360.0, "phase: expected 0..<360 deg, but got 360 deg"),
        (float("nan"), 21.5, 0.0, "amplitude: expected a finite number, but got nan"),
        (-1.0, 21.5, 0.0, "but got -1 N"),
    ],
)
def test_out_of_range_commands_are_refused_before_sending(
        client_bus: can.BusABC, scripted_drive: DriveFactory, amplitude: float,
        frequency: float, phase: float, fragment: str) -> None:
    drive = scripted_drive(clock="lockstep")
    frames = FrameLog()
    with DriveClient(client_bus, clock="lockstep") as client:
        client.add_listener(frames)
        with pytest.raises(CommandInvalid) as info:
            client.command_force(amplitude, frequency, phase)
        client.identity()  # a round trip: anything sent before it has arrived by now
    assert fragment in str(info.value)
    assert "ForceCommand" not in drive.names_received()
    assert 0x020 not in frames.ids(is_rx=False)


def test_amplitude_limit_follows_four_m_r_omega_squared() -> None:
    from drivers.limits import CommandLimits

    limits = CommandLimits()
    expected = 4 * 0.02 * (2 * math.pi * 21.5) ** 2  # paper eq. 3 with dtheta = 0
    assert limits.max_amplitude_n(21.5) == pytest.approx(expected, rel=1e-12)
    limits.check(expected * (1 - 1e-9), 21.5, 0.0)
    with pytest.raises(CommandInvalid):
        limits.check(expected + 0.1, 21.5, 0.0)


@pytest.mark.parametrize(("clock", "bound_s"), [("lockstep", 0.3), ("realtime", 0.2)])
def test_missing_acknowledgement_times_out(
        client_bus: can.BusABC, scripted_drive: DriveFactory, clock: str,
        bound_s: float) -> None:
    # realtime waits ack_timeout_s; lockstep, where an answer costs no drive time, waits
    # for the hung-process backstop instead (lowered here: nothing ever answers)
    scripted_drive(clock=clock, answer_commands=False)
    with DriveClient(client_bus, clock=clock,  # type: ignore[arg-type]
                     ack_timeout_s=0.2, lockstep_backstop_s=0.3) as client:
        started = time.monotonic()
        with pytest.raises(TelemetryTimeout) as info:
            client.set_force(100.0, 21.5, 0.0)
        waited = time.monotonic() - started
    assert str(info.value).startswith(
        "no acknowledgement of ForceCommand (100 N, 21.5 Hz, 0 deg), sequence 0, from the "
        f"drive within {bound_s:g} s (last drive time ")
    assert waited >= bound_s  # a lower bound: a busy machine only makes it longer


def test_silent_drive_leaves_the_grant_unanswered_naming_the_last_drive_time(
        client_bus: can.BusABC, scripted_drive: DriveFactory) -> None:
    # the backstop must only outlast the answer to the first grant; after the silence
    # nothing answers, so the outcome is the same for any backstop
    scripted_drive(clock="lockstep", silent_after_us=100_000)
    with (DriveClient(client_bus, clock="lockstep", telemetry_timeout_s=0.2,
                      lockstep_backstop_s=2.0) as client,
          pytest.raises(TelemetryTimeout) as info):
        client.advance_until(300_000)
    assert str(info.value) == ("the drive did not answer the time grant to drive time "
                               "0.200000 s: nothing valid received for 2 s of wall time "
                               "(last drive time 0.100000 s)")


@pytest.mark.parametrize(("timeout_s", "detected_us"), [(0.15, 300_000), (0.2999, 400_000),
                                                        (0.3, 500_000)])
def test_lockstep_telemetry_timeout_is_drive_time_without_telemetry(
        client_bus: can.BusABC, scripted_drive: DriveFactory, timeout_s: float,
        detected_us: int) -> None:
    # telemetry stops after 0.1 s, DriveStatus answers every 100 ms grant: the first grant
    # ending more than the timeout after 0.1 s fails (at 0.4 s 0.3 s have passed without:
    # more than 0.2999 s, not more than 0.3 s)
    scripted_drive(clock="lockstep", telemetry_until_us=100_000)
    with DriveClient(client_bus, clock="lockstep", telemetry_timeout_s=timeout_s) as client:
        with pytest.raises(TelemetryTimeout) as info:
            client.advance_until(1_000_000)
        stopped_at = client.drive_time_us
    assert stopped_at == detected_us
    assert str(info.value) == (
        f"no telemetry from the drive for {timeout_s:g} s of drive time (none since drive "
        f"time 0.100000 s; drive time now {detected_us / 1e6:.6f} s)")


def test_lockstep_does_not_time_out_on_a_slow_machine(
        client_bus: can.BusABC, scripted_drive: DriveFactory) -> None:
    # each grant answered 0.4 s of wall time late, twice the telemetry timeout: in lockstep
    # that is no loss of telemetry (the run is the same, only slower)
    drive = scripted_drive(clock="lockstep", grant_delay_s=0.4)
    with DriveClient(client_bus, clock="lockstep", telemetry_timeout_s=0.2) as client:
        reached = client.advance_until(300_000)
        snap = client.telemetry()
    assert reached == 300_000
    assert [int(s["GrantUntil"]) for n, s in drive.received if n == "TimeGrant"] == [
        100_000, 200_000, 300_000]
    np.testing.assert_array_equal(snap.force.time_us, np.arange(1_000, 300_001, 1_000))


def test_drive_fault_stops_advance_unless_allowed(
        client_bus: can.BusABC, scripted_drive: DriveFactory) -> None:
    scripted_drive(clock="lockstep", fault_at_us=120_000, fault_bits=0b10001)
    with DriveClient(client_bus, clock="lockstep") as client:
        with pytest.raises(DriveFault) as info:
            client.advance_until(300_000)
        stopped_at = client.drive_time_us
        reached = client.advance_until(300_000, allow_fault=True)
    assert info.value.fault_bits == 0b10001
    assert "watchdog, position_tracking" in str(info.value)
    assert 120_000 <= stopped_at < 300_000
    assert reached == 300_000


def test_drive_time_unwraps_across_the_u32_boundary(
        client_bus: can.BusABC, scripted_drive: DriveFactory) -> None:
    start = (1 << 32) - 150_000
    scripted_drive(clock="lockstep", start_us=start)
    with DriveClient(client_bus, clock="lockstep") as client:
        synced = client.advance_until(0)  # first grant: the drive reports where it is
        reached = client.advance_until(synced + 200_000)
        snap = client.telemetry()
    assert synced == 1 << 32
    assert reached == (1 << 32) + 200_000
    # the scripted drive samples on whole milliseconds of its clock
    expected = np.arange((start // 1_000 + 1) * 1_000, (1 << 32) + 200_001, 1_000)
    np.testing.assert_array_equal(snap.force.time_us, expected)
    assert expected[0] < (1 << 32) < expected[-1]
    np.testing.assert_array_equal(snap.positions.time_us, snap.force.time_us)


def test_realtime_waits_for_telemetry(client_bus: can.BusABC,
                                      scripted_drive: DriveFactory) -> None:
    wall_before_drive = time.monotonic()
    drive = scripted_drive(clock="realtime")
    with DriveClient(client_bus, clock="realtime") as client:
        first = client.advance_until(1)
        target = first + 300_000
        reached = client.advance_until(target)
        wall_now = time.monotonic()
        snap = client.telemetry()
    assert reached >= target
    # the drive's clock is the wall clock: the time reached cannot be ahead of the wall time
    # since the drive started (a busy machine only delays the client, never the reverse;
    # the time waited in the second call alone can be short when telemetry queued up)
    assert (reached - drive.start_us) / 1e6 <= wall_now - wall_before_drive
    assert np.all(np.diff(snap.force.time_us) == 1_000)


def test_realtime_client_sends_no_grants(client_bus: can.BusABC,
                                         scripted_drive: DriveFactory) -> None:
    drive = scripted_drive(clock="realtime")
    with DriveClient(client_bus, clock="realtime") as client:
        client.advance_until(client.advance_until(1) + 100_000)
    assert "TimeGrant" not in drive.names_received()


def test_identity_pages_are_assembled(client_bus: can.BusABC,
                                      scripted_drive: DriveFactory) -> None:
    scripted_drive(clock="lockstep")
    with DriveClient(client_bus, clock="lockstep") as client:
        identity = client.identity()
    assert identity.firmware_version == (2, 3, 4)
    assert identity.protocol_version == (1, 0)
    assert identity.serial_number == 123456
    assert identity.build_hash == 0xDEADBEEF
    assert identity.strategy == Strategy.CROSS_COUPLED
    assert identity.version_string == "2.3.4+cross-coupled.deadbeef"


def test_listeners_see_both_directions_and_heartbeats_are_valid(
        client_bus: can.BusABC, scripted_drive: DriveFactory) -> None:
    drive = scripted_drive(clock="lockstep")
    frames = FrameLog()
    with DriveClient(client_bus, clock="lockstep", heartbeat_period_s=0.02) as client:
        client.add_listener(frames)
        client.set_force(100.0, 21.5, 0.0)
        client.advance_until(60_000)
        deadline = time.monotonic() + 30.0  # paced by the wall clock: wait for 5, however slow
        while sum(n == "Heartbeat" for n in drive.names_received()) < 5 \
                and time.monotonic() < deadline:
            time.sleep(0.02)
    sent, received = frames.ids(is_rx=False), frames.ids(is_rx=True)
    assert {0x020, 0x030, 0x040} <= set(sent)
    assert {0x100, 0x110, 0x200, 0x201} <= set(received)
    heartbeats = [s for n, s in drive.received if n == "Heartbeat"]
    assert len(heartbeats) >= 5
    assert drive.rx.stats.errors == 0 and drive.rx.stats.lost == 0
    assert client.stats.errors == 0 and client.stats.ok > 100


def test_close_is_idempotent_and_leaves_the_bus_open(client_bus: can.BusABC) -> None:
    client = DriveClient(client_bus).start()
    client.close()
    client.close()
    client_bus.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
    with pytest.raises(Exception, match="not running"):
        client.enable()


def test_progress_hook_is_called_at_most_five_times_per_wall_second(
        client_bus: can.BusABC, scripted_drive: DriveFactory) -> None:
    # lockstep, each 100 ms grant answered 0.25 s late: every grant takes longer than the
    # 0.2 s progress interval, so each of the 7 grants sees at least one call, whatever the
    # load; calls are at least the interval apart, so at most wall / interval + 1 of them
    scripted_drive(clock="lockstep", grant_delay_s=0.25)
    calls: list[tuple[int, float | None]] = []
    with DriveClient(client_bus, clock="lockstep",
                     progress=lambda t, a: calls.append((t, a))) as client:
        client.set_force(250.0, 20.0, 0.0)
        started = time.monotonic()
        client.advance_until(700_000)
        wall = time.monotonic() - started
    assert 7 <= len(calls) <= wall / PROGRESS_INTERVAL_S + 1
    times = [t for t, _ in calls]
    assert times == sorted(times) and times[-1] >= 600_000
    assert calls[-1][1] == pytest.approx(250.0, rel=0.02)  # the last 200 samples' amplitude
