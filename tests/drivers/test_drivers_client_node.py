"""DriveClient against the virtual actuator's CAN node with the ideal drive model.

Over python-can's virtual bus in both clocks, and across processes over TCP
through the project's socketcand server with python-can's stock client.
"""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from drivers.client import DriveClient
from drivers.errors import CommandRejected, TelemetryTimeout
from drivers.limits import CommandLimits
from drivers.protocol import CommandResult, DriveState, Strategy
from drivers.telemetry_buffer import TelemetrySnapshot
from virtual_hw.ideal_model import build_ideal_drive
from virtual_hw.interface import LinkDefects
from virtual_hw.node import VirtualActuatorNode

PEER_SCRIPT = Path(__file__).with_name("socketcand_peer_process.py")
# Enable -> RUNNING takes 0.9 s spin-up + 0.2 s force ramp (virtual_hw.supervisor defaults).
RUNNING_AFTER_US = 1_300_000


@pytest.fixture
def node_bus(virtual_channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel=virtual_channel)
    yield bus
    bus.shutdown()


def sine_fit(time_us: np.ndarray, values: np.ndarray, frequency_hz: float) -> tuple[float, float]:
    """Least-squares amplitude and phase (deg) of ``A cos(w t + phi)`` at a known frequency."""
    w_t = 2 * np.pi * frequency_hz * time_us * 1e-6
    basis = np.column_stack([np.cos(w_t), np.sin(w_t), np.ones_like(w_t)])
    (a, b, _), *_ = np.linalg.lstsq(basis, values, rcond=None)
    return float(math.hypot(a, b)), math.degrees(math.atan2(-b, a)) % 360.0


def run_session(client: DriveClient) -> TelemetrySnapshot:
    client.select_strategy(Strategy.CROSS_COUPLED)
    client.enable()
    client.set_force(300.0, 21.5, 0.0)
    client.advance_until(RUNNING_AFTER_US)
    client.set_force(200.0, 21.5, 180.0)
    client.advance_until(RUNNING_AFTER_US + 400_000)
    return client.telemetry()


def test_lockstep_session_over_the_virtual_bus(client_bus: can.BusABC,
                                               node_bus: can.BusABC) -> None:
    model = build_ideal_drive(Strategy.PARALLEL)
    with VirtualActuatorNode(node_bus, model, clock="lockstep"), \
            DriveClient(client_bus, clock="lockstep") as client:
        identity = client.identity()
        expected_version = model.identity.version_string  # names the strategy selected now
        snap = run_session(client)
        status = client.status
        stats = client.stats
    assert identity.version_string == expected_version
    assert model.identity.strategy == Strategy.CROSS_COUPLED  # after select_strategy
    assert status is not None and status.state == DriveState.RUNNING
    assert status.strategy == Strategy.CROSS_COUPLED
    assert client.drive_time_us == RUNNING_AFTER_US + 400_000
    assert np.all(np.diff(snap.force.time_us) == 1_000)
    np.testing.assert_array_equal(snap.positions.time_us, snap.force.time_us)
    last = snap.force.time_us > RUNNING_AFTER_US + 100_000  # after the phase step settled
    amplitude, phase = sine_fit(snap.force.time_us[last], snap.force.force_n[last], 21.5)
    assert amplitude == pytest.approx(200.0, abs=1.0)
    assert math.cos(math.radians(phase - 180.0)) > math.cos(math.radians(1.0))
    assert stats.errors == 0 and stats.lost == 0


def test_lockstep_sessions_are_identical(virtual_channel: str) -> None:
    snapshots = []
    for run in range(2):
        channel = f"{virtual_channel}-run{run}"
        with can.Bus(interface="virtual", channel=channel) as node_bus, \
                can.Bus(interface="virtual", channel=channel) as client_bus, \
                VirtualActuatorNode(node_bus, build_ideal_drive(), clock="lockstep"), \
                DriveClient(client_bus, clock="lockstep") as client:
            snapshots.append(run_session(client))
    first, second = snapshots
    assert first.force.time_us.size > 1_500
    for series in ("force", "positions", "speeds", "currents", "status"):
        a, b = getattr(first, series), getattr(second, series)
        for name in a.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name),
                                          err_msg=f"{series}.{name}")


def test_drive_refuses_what_the_bench_was_told_to_allow(client_bus: can.BusABC,
                                                        node_bus: can.BusABC) -> None:
    wide = CommandLimits(frequency_max_hz=30.0)  # a mis-configured station, say
    with VirtualActuatorNode(node_bus, build_ideal_drive(), clock="lockstep"), \
            DriveClient(client_bus, clock="lockstep", limits=wide) as client, \
            pytest.raises(CommandRejected) as info:
        client.set_force(100.0, 25.0, 0.0)
    assert info.value.code == int(CommandResult.FREQUENCY_OUT_OF_BAND)
    assert "FREQUENCY_OUT_OF_BAND" in str(info.value)


def test_realtime_session_over_the_virtual_bus(client_bus: can.BusABC,
                                               node_bus: can.BusABC) -> None:
    with VirtualActuatorNode(node_bus, build_ideal_drive(), clock="realtime"), \
            DriveClient(client_bus, clock="realtime") as client:
        start = client.advance_until(1)
        ack = client.enable()
        client.set_force(300.0, 21.5, 0.0)
        reached = client.advance_until(start + 600_000)
        snap = client.telemetry()
        status = client.status
    assert reached >= start + 600_000
    assert start <= ack.applied_time_us <= reached
    assert status is not None and status.state == DriveState.SPIN_UP
    assert np.all(np.diff(snap.force.time_us) == 1_000)
    assert client.stats.errors == 0


def test_cross_process_over_socketcand() -> None:
    peer = subprocess.Popen([sys.executable, str(PEER_SCRIPT)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert peer.stdout is not None
        line = peer.stdout.readline().strip()
        assert line.startswith("port "), f"peer did not start: {line!r}"
        port = int(line.split()[1])
        with can.Bus(interface="socketcand", host="127.0.0.1", port=port,
                     channel="vcan0") as bus, \
                DriveClient(bus, clock="lockstep", telemetry_timeout_s=2.0) as client:
            identity = client.identity(timeout_s=3.0)
            client.enable()
            client.set_force(250.0, 21.5, 0.0)
            reached = client.advance_until(RUNNING_AFTER_US)
            status = client.status
            errors = client.stats.errors
    finally:
        if peer.stdin is not None:
            peer.stdin.close()
        try:
            peer.wait(timeout=10)
        except subprocess.TimeoutExpired:
            peer.kill()
            peer.wait()
        if peer.stdout is not None:
            peer.stdout.close()
    assert identity.serial_number == build_ideal_drive().identity.serial_number
    assert reached == RUNNING_AFTER_US
    assert status is not None and status.state == DriveState.RUNNING
    assert errors == 0
    assert peer.returncode == 0


def test_corrupted_telemetry_is_counted_and_never_used(client_bus: can.BusABC,
                                                       node_bus: can.BusABC) -> None:
    node = VirtualActuatorNode(node_bus, build_ideal_drive(), clock="lockstep",
                               link_defects=LinkDefects(corrupt_every_n=7))
    with node, DriveClient(client_bus, clock="lockstep") as client:
        client.advance_until(300_000)
        snap = client.telemetry()
        stats = client.stats
    assert node.frames_corrupted > 50
    assert stats.bad_crc == node.frames_corrupted
    streams: dict[str, Any] = {"TelemetryForce": snap.force, "TelemetryPosition": snap.positions,
               "TelemetrySpeed": snap.speeds, "TelemetryCurrent": snap.currents}
    for name, series in streams.items():
        refused = stats.per_message[name].get("bad_crc", 0)
        assert series.time_us.size + refused == node.frames_sent[name], name
        assert np.all(np.diff(series.time_us) > 0)


def test_drive_that_stops_answering_leaves_its_grant_unanswered(client_bus: can.BusABC,
                                                               node_bus: can.BusABC) -> None:
    # silent from 0.2 s: the last frame is the 1 ms sample at 0.199 s, the grant to 0.2 s
    # gets no end-of-grant DriveStatus; the backstop only has to outlast a loaded machine's
    # answer to the grants before (nothing answers after the silence, whatever its length)
    node = VirtualActuatorNode(node_bus, build_ideal_drive(), clock="lockstep",
                               link_defects=LinkDefects(stop_answering_at_s=0.2))
    with node, DriveClient(client_bus, clock="lockstep", lockstep_backstop_s=2.0) as client, \
            pytest.raises(TelemetryTimeout) as info:
        client.advance_until(500_000)
    assert str(info.value) == (
        "the drive did not answer the time grant to drive time 0.200000 s: nothing valid "
        "received for 2 s of wall time (last drive time 0.199000 s)")


@pytest.mark.parametrize(("timeout_s", "detected_us"), [(0.3, 600_000), (0.301, 700_000)])
def test_telemetry_dropout_in_lockstep_is_measured_in_drive_time(
        client_bus: can.BusABC, node_bus: can.BusABC, timeout_s: float,
        detected_us: int) -> None:
    # no telemetry from 0.3 s on, DriveStatus answers every grant: the last sample is at
    # 0.299 s; the first answered grant (100 ms each) more than the timeout after it fails
    # (at 0.6 s: 0.301 s without, which is not more than a 0.301 s timeout)
    node = VirtualActuatorNode(node_bus, build_ideal_drive(), clock="lockstep",
                               link_defects=LinkDefects(dropout_start_s=0.3,
                                                        dropout_duration_s=float("inf")))
    with node, DriveClient(client_bus, clock="lockstep", telemetry_timeout_s=timeout_s) \
            as client:
        with pytest.raises(TelemetryTimeout) as info:
            client.advance_until(2_000_000)
        stopped_at = client.drive_time_us
    assert stopped_at == detected_us
    assert str(info.value) == (
        f"no telemetry from the drive for {timeout_s:g} s of drive time (none since drive "
        f"time 0.299000 s; drive time now {detected_us / 1e6:.6f} s)")
