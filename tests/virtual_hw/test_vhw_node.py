"""The CAN node over python-can's virtual bus, driven by frames built with the codec."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import can
import numpy as np
import pytest

from drivers.codec import Codec, ReceivedFrame, Receiver, Transmitter
from drivers.drive_time import unwrap
from drivers.protocol import CommandKind, CommandResult, ControlRequest, DriveState, FaultBit
from virtual_hw.embedded import EmbeddedActuator, start_embedded
from virtual_hw.ideal_model import build_ideal_drive
from virtual_hw.interface import LinkDefects
from virtual_hw.node import ClockMode
from virtual_hw.supervisor import reference_phase_rad

CODEC = Codec()


@dataclass
class Bench:
    """The bench side: a bus, a transmitter, and every decoded frame received."""

    actuator: EmbeddedActuator
    bus: can.BusABC
    tx: Transmitter = field(default_factory=lambda: Transmitter(CODEC))
    rx: Receiver = field(default_factory=lambda: Receiver(CODEC))
    frames: list[ReceivedFrame] = field(default_factory=list)
    raw: list[tuple[int, bytes]] = field(default_factory=list)

    def send(self, name: str, **signals: float) -> None:
        self.bus.send(self.tx.message(name, signals))

    def receive_until(self, done: object, timeout: float = 5.0) -> list[ReceivedFrame]:
        """Collect frames until ``done(frame)`` is true; return the frames of this call."""
        got: list[ReceivedFrame] = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            frame = self.rx.receive(msg)
            self.raw.append((msg.arbitration_id, bytes(msg.data)))
            got.append(frame)
            if callable(done) and done(frame):
                break
        else:
            raise TimeoutError("expected frame did not arrive")
        self.frames.extend(got)
        return got

    def drain(self, seconds: float) -> list[ReceivedFrame]:
        got = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            msg = self.bus.recv(0.02)
            if msg is not None:
                got.append(self.rx.receive(msg))
        self.frames.extend(got)
        return got

    def grant(self, until_us: int) -> list[ReceivedFrame]:
        self.send("TimeGrant", GrantUntil=until_us & 0xFFFFFFFF)
        return self.receive_until(lambda f: f.name == "DriveStatus" and f.signals is not None
                                  and f.signals["DriveTime"] == until_us & 0xFFFFFFFF)

    def ack(self) -> ReceivedFrame:
        return self.receive_until(lambda f: f.name == "CommandStatus", timeout=2.0)[-1]


@pytest.fixture
def make_bench() -> Iterator[object]:
    opened: list[Bench] = []

    def factory(clock: ClockMode = "lockstep", defects: LinkDefects | None = None,
                **drive: object) -> Bench:
        actuator = start_embedded(lambda: build_ideal_drive(**drive),  # type: ignore[arg-type]
                                  clock=clock, link_defects=defects or LinkDefects())
        bench = Bench(actuator, can.Bus(interface="virtual", channel=actuator.channel))
        opened.append(bench)
        return bench

    yield factory
    for bench in opened:
        bench.bus.shutdown()
        bench.actuator.stop()


def named(frames: list[ReceivedFrame], name: str) -> list[dict[str, float]]:
    return [dict(f.signals) for f in frames if f.name == name and f.signals is not None]


def test_grant_sends_telemetry_up_to_grant_until_in_order(make_bench) -> None:  # type: ignore[no-untyped-def]
    bench = make_bench()
    frames = bench.grant(100_000)
    # the periodic status at 100 ms already closes the grant: only the end-of-grant one follows
    assert len(named(frames, "CommandStatus")) == 2
    rest = bench.drain(0.3)
    assert [f.name for f in rest] == ["DriveStatus"]
    frames += rest
    force = named(frames, "TelemetryForce")
    assert [int(f["DriveTime"]) for f in force] == list(range(1_000, 100_001, 1_000))
    assert len(named(frames, "TelemetryPosition")) == 100
    assert [int(f["DriveTimeLow"]) for f in named(frames, "TelemetrySpeed")] == \
        list(range(10_000, 100_001, 10_000))
    assert len(named(frames, "TelemetryCurrent")) == 10
    status = [int(f["DriveTime"]) for f in named(frames, "DriveStatus")]
    assert status == [20_000, 40_000, 60_000, 80_000, 100_000, 100_000]
    assert len(named(frames, "CommandStatus")) == 2  # repeats at 50 and 100 ms
    # drive-time order across messages: each frame's time is >= the previous one's
    times = []
    for f in frames:
        if f.signals is None:
            continue
        if "DriveTime" in f.signals and f.name != "CommandStatus":
            times.append(int(f.signals["DriveTime"]))
        elif "DriveTimeLow" in f.signals:
            times.append(int(f.signals["DriveTimeLow"]))
    assert times == sorted(times)
    assert bench.rx.stats.errors == 0 and bench.rx.stats.lost == 0
    sent = bench.actuator.node.frames_sent
    assert sent["TelemetryForce"] == 100 and sent["DriveStatus"] == 6


def test_commands_are_acknowledged_with_applied_time(make_bench) -> None:  # type: ignore[no-untyped-def]
    bench = make_bench()
    bench.grant(30_000)
    bench.send("ForceCommand", Sequence=5, Amplitude=500.0, Frequency=21.5, Phase=90.0)
    ack = bench.ack().signals
    assert ack is not None
    assert (ack["Sequence"], ack["Kind"], ack["Result"], ack["AppliedTime"]) == \
        (5, CommandKind.FORCE, CommandResult.APPLIED, 30_000)
    bench.send("ForceCommand", Sequence=6, Amplitude=3000.0, Frequency=21.5, Phase=0.0)
    ack = bench.ack().signals
    assert ack is not None and ack["Result"] == CommandResult.AMPLITUDE_OUT_OF_RANGE
    bench.send("Control", Sequence=7, Request=ControlRequest.SELECT_STRATEGY, Strategy=3)
    ack = bench.ack().signals
    assert ack is not None
    assert (ack["Kind"], ack["Result"]) == (CommandKind.CONTROL, CommandResult.UNKNOWN_STRATEGY)
    frames = bench.grant(60_000)
    repeat = named(frames, "CommandStatus")[-1]
    assert repeat["Sequence"] == 7 and repeat["Result"] == CommandResult.UNKNOWN_STRATEGY
    assert named(frames, "DriveStatus")[-1]["LastSequence"] == 7


def test_identity_pages(make_bench) -> None:  # type: ignore[no-untyped-def]
    bench = make_bench(serial_number=4242)
    bench.send("IdentityRequest")
    frames = bench.receive_until(
        lambda f: f.name == "Identity" and f.signals is not None and f.signals["Page"] == 2)
    pages = {int(p["Page"]): p for p in named(frames, "Identity")}
    ident = bench.actuator.model.identity
    assert pages[0]["FirmwareMajor"] == ident.firmware_version[0]
    assert pages[0]["ProtocolMajor"] == 1
    assert pages[1]["SerialNumber"] == 4242
    assert pages[2]["BuildHash"] == ident.build_hash
    assert pages[2]["StrategyId"] == int(ident.strategy)


def _script(bench: Bench) -> list[tuple[int, bytes]]:
    bench.send("ForceCommand", Sequence=1, Amplitude=700.0, Frequency=21.5, Phase=45.0)
    bench.ack()
    bench.send("Control", Sequence=2, Request=ControlRequest.ENABLE, Strategy=1)
    bench.ack()
    for k in range(1, 31):
        bench.grant(k * 50_000)
        if k == 20:
            bench.send("ForceCommand", Sequence=3, Amplitude=400.0, Frequency=22.5, Phase=180.0)
            bench.ack()
    return [(i, d) for i, d in bench.raw if i >= 0x100]


def test_lockstep_is_deterministic_bit_identical(make_bench) -> None:  # type: ignore[no-untyped-def]
    first = _script(make_bench())
    second = _script(make_bench())
    assert len(first) > 3000
    assert first == second


def test_ideal_force_is_known_truth(make_bench) -> None:  # type: ignore[no-untyped-def]
    bench = make_bench()
    _script(bench)
    force = named(bench.frames, "TelemetryForce")
    t = unwrap([f["DriveTime"] for f in force])
    value = np.array([f["Force"] for f in force])
    acks = [f.signals for f in bench.frames if f.name == "CommandStatus" and f.signals
            and f.signals["Kind"] == CommandKind.FORCE and f.signals["Result"] == 0]
    applied = sorted({int(a["AppliedTime"]) for a in acks})
    assert len(applied) == 2
    psi = reference_phase_rad(t, applied, [21.5, 22.5])
    late = t > applied[1] + 100_000
    expected = 400.0 * np.cos(psi[late] + math.pi)
    assert np.max(np.abs(value[late] - expected)) < 0.06  # 0.1 N telemetry resolution


def test_bad_frames_are_counted_and_ignored(make_bench) -> None:  # type: ignore[no-untyped-def]
    bench = make_bench()
    msg = bench.tx.message("ForceCommand", {"Sequence": 9, "Amplitude": 100.0,
                                            "Frequency": 21.5, "Phase": 0.0})
    data = bytearray(msg.data)
    data[0] ^= 0x55
    bench.bus.send(can.Message(arbitration_id=msg.arbitration_id, data=bytes(data),
                               is_extended_id=False))
    bench.bus.send(can.Message(arbitration_id=0x7AA, data=b"\x00", is_extended_id=False))
    frames = bench.grant(10_000)
    assert not named(frames, "CommandStatus")  # no ack for the corrupted command
    stats = bench.actuator.node.receiver.stats
    assert stats.bad_crc == 1 and stats.unknown_id == 1
    assert bench.actuator.model.supervisor.set_point.amplitude_n == 0.0


def test_watchdog_through_a_long_grant(make_bench) -> None:  # type: ignore[no-untyped-def]
    bench = make_bench()
    bench.send("Control", Sequence=1, Request=ControlRequest.ENABLE, Strategy=1)
    bench.ack()
    frames = bench.grant(400_000)  # one grant longer than the 250 ms watchdog
    status = named(frames, "DriveStatus")
    faulted = [s for s in status if s["State"] == DriveState.FAULT]
    assert faulted and int(faulted[0]["DriveTime"]) == 260_000  # first status after 250 ms
    assert all(int(s["FaultBits"]) == FaultBit.WATCHDOG for s in faulted)
    assert status[0]["State"] == DriveState.SPIN_UP


def test_link_defects_dropout_and_corruption(make_bench) -> None:  # type: ignore[no-untyped-def]
    bench = make_bench(defects=LinkDefects(dropout_start_s=0.05, dropout_duration_s=0.03,
                                           corrupt_every_n=7))
    frames = bench.grant(100_000)
    force_times = [int(f["DriveTime"]) for f in named(frames, "TelemetryForce")]
    assert not [t for t in force_times if 50_000 <= t < 80_000]
    assert [t for t in force_times if 40_000 <= t < 50_000]
    assert [t for t in force_times if 80_000 <= t <= 100_000]
    node = bench.actuator.node
    assert node.frames_dropped == 30 + 30 + 3 + 3
    assert bench.rx.stats.bad_crc == node.frames_corrupted > 0
    assert bench.rx.stats.lost > 0  # the counters ran on during the dropout


def test_link_defect_stop_answering(make_bench) -> None:  # type: ignore[no-untyped-def]
    bench = make_bench(defects=LinkDefects(stop_answering_at_s=0.05))
    bench.grant(40_000)
    bench.send("TimeGrant", GrantUntil=100_000)
    with pytest.raises(TimeoutError):
        bench.receive_until(lambda f: f.name == "DriveStatus" and f.signals is not None
                            and f.signals["DriveTime"] == 100_000, timeout=0.5)
    late = [f for f in bench.frames if f.name == "TelemetryForce" and f.signals
            and f.signals["DriveTime"] >= 50_000]
    assert not late


def test_realtime_runs_on_the_wall_clock_never_ahead_of_it(  # type: ignore[no-untyped-def]
        make_bench) -> None:
    # how closely it keeps up is a timing figure of a quiet machine (benchmarks/wall_clock.py);
    # here only what load cannot change: it advances, never ahead of the wall clock, and its
    # telemetry has no hole
    start = time.monotonic()
    bench = make_bench(clock="realtime")
    deadline = time.monotonic() + 0.6
    frames = []
    while time.monotonic() < deadline or not frames:
        msg = bench.bus.recv(0.05)
        if msg is not None:
            frames.append(bench.rx.receive(msg))
    drive_s = bench.actuator.model.time_us * 1e-6
    elapsed = time.monotonic() - start
    assert 0 < drive_s <= elapsed + 0.002  # one 2 ms realtime slice at most ahead
    force = np.array([f["DriveTime"] for f in named(frames, "TelemetryForce")])
    assert force.size > 0 and np.all(np.diff(force) == 1_000)
    # a grant is ignored by the realtime clock
    bench.send("TimeGrant", GrantUntil=100_000_000)
    time.sleep(0.1)
    assert bench.actuator.model.time_us < 10_000_000


def test_embedded_stop_is_idempotent() -> None:
    actuator = start_embedded(build_ideal_drive)
    assert actuator.node.running
    actuator.stop()
    actuator.stop()
    assert not actuator.node.running


def _node_stream(interface: str, defects: LinkDefects) -> tuple[list[tuple[int, bytes]],
                                                               dict[str, int], int, int]:
    """Every frame the node sends for a fixed command sequence, on one interface."""
    import uuid

    from virtual_hw.node import VirtualActuatorNode

    channel = f"node-stream-{uuid.uuid4().hex[:8]}"
    extra = {"share_sent": True} if interface == "inprocess" else {}
    node_bus = can.Bus(interface=interface, channel=channel, **extra)
    sink = can.Bus(interface=interface, channel=channel)
    try:
        node = VirtualActuatorNode(node_bus, build_ideal_drive(), link_defects=defects)
        tx = Transmitter(CODEC)
        node._handle(tx.message("Control", {"Request": 1, "Strategy": 1, "Sequence": 1}))
        node._handle(tx.message("ForceCommand", {"Amplitude": 700, "Frequency": 21.5,
                                                 "Sequence": 2}))
        for k in range(1, 16):
            node._handle(tx.message("TimeGrant", {"GrantUntil": k * 70_000}))
        frames = []
        while (msg := sink.recv(0)) is not None:
            frames.append((msg.arbitration_id, bytes(msg.data)))
        return frames, dict(node.frames_sent), node.frames_dropped, node.frames_corrupted
    finally:
        node_bus.shutdown()
        sink.shutdown()


@pytest.mark.parametrize("defects", [
    LinkDefects(),
    LinkDefects(corrupt_every_n=13, dropout_start_s=0.3, dropout_duration_s=0.2),
    LinkDefects(stop_answering_at_s=0.61),
], ids=["none", "corrupt+dropout", "stop-answering"])
def test_batched_and_frame_by_frame_sending_give_the_same_frames(defects: LinkDefects) -> None:
    batched = _node_stream("inprocess", defects)  # InProcessBus.send_batch
    single = _node_stream("virtual", defects)  # bus.send per frame
    assert batched == single
    frames, sent, dropped, corrupted = batched
    assert len(frames) == sum(sent.values()) > 1000
    if defects.corrupt_every_n:
        assert dropped > 0 and corrupted > 0
        assert sum(not CODEC.check(i, d).usable for i, d in frames) == corrupted
    if defects.stop_answering_at_s is not None:
        assert len(frames) < len(_node_stream("virtual", LinkDefects())[0])
