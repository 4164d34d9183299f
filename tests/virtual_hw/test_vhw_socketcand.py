"""The socketcand server with python-can's stock ``socketcand`` client over 127.0.0.1."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

import can
import pytest

from drivers.codec import Codec, Receiver, Transmitter
from virtual_hw.embedded import EmbeddedActuator, start_embedded
from virtual_hw.ideal_model import build_ideal_drive
from virtual_hw.socketcand_server import (
    MalformedFrame,
    SocketcandError,
    SocketcandServer,
    frame_to_text,
    parse_host_port,
    text_to_frame,
)

CODEC = Codec()


@pytest.fixture
def served() -> Iterator[tuple[EmbeddedActuator, SocketcandServer]]:
    actuator = start_embedded(build_ideal_drive)
    hub = can.Bus(interface="virtual", channel=actuator.channel)
    server = SocketcandServer(hub, port=0).start()
    try:
        yield actuator, server
    finally:
        server.stop()
        hub.shutdown()
        actuator.stop()


def client(server: SocketcandServer) -> can.BusABC:
    return can.Bus(interface="socketcand", host="127.0.0.1", port=server.port, channel="vcan0")


def receive(bus: can.BusABC, frame_id: int, timeout: float = 30.0) -> can.Message:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = bus.recv(0.1)
        if msg is not None and msg.arbitration_id == frame_id:
            return msg
    raise TimeoutError(f"no frame 0x{frame_id:03X}")


def test_two_clients_see_each_others_frames(served) -> None:  # type: ignore[no-untyped-def]
    _, server = served
    a, b = client(server), client(server)
    try:
        assert server.client_count == 2
        # b gets frames once past the attach delay of a client that has not sent yet: a sends
        # until b has one, however long the machine takes to get there
        deadline = time.monotonic() + 30.0
        while True:
            a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02\x03",
                               is_extended_id=False))
            with contextlib.suppress(TimeoutError):
                got = receive(b, 0x123, timeout=0.2)
                break
            assert time.monotonic() < deadline, "b never received a's frame"
        assert bytes(got.data) == b"\x01\x02\x03" and not got.is_extended_id
        b.send(can.Message(arbitration_id=0x1ABCDEF0, data=b"", is_extended_id=True))
        back = receive(a, 0x1ABCDEF0)
        assert back.is_extended_id and back.dlc == 0
    finally:
        a.shutdown()
        b.shutdown()


def test_node_answers_across_tcp(served) -> None:  # type: ignore[no-untyped-def]
    actuator, server = served
    bench = client(server)
    tx, rx = Transmitter(CODEC), Receiver(CODEC)
    try:
        bench.send(tx.message("IdentityRequest"))
        ident = rx.receive(receive(bench, CODEC.frame_id("Identity")))
        assert ident.signals is not None and ident.signals["Page"] == 0
        bench.send(tx.message("TimeGrant", {"GrantUntil": 20_000}))
        forces = 0
        deadline = time.monotonic() + 30.0  # a bound no load reaches: the loop ends on the status
        while time.monotonic() < deadline:
            msg = bench.recv(0.1)
            if msg is None:
                continue
            frame = rx.receive(msg)
            forces += frame.name == "TelemetryForce"
            if (frame.name == "DriveStatus" and frame.signals is not None
                    and frame.signals["DriveTime"] == 20_000):
                break
        assert forces == 20
        assert rx.stats.errors == 0
        assert actuator.model.time_us == 20_000
        assert server.frames_from_clients == 2
    finally:
        bench.shutdown()


def test_text_round_trip() -> None:
    msg = can.Message(arbitration_id=0x20, data=bytes([0, 0xAB, 7]), is_extended_id=False,
                      timestamp=12.5)
    assert frame_to_text(msg) == "< frame 020 12.500000 00AB07 >"
    parsed = text_to_frame("< send 20 3 0 ab 7 >")
    assert parsed is not None and bytes(parsed.data) == bytes([0, 0xAB, 7])
    with pytest.raises(MalformedFrame, match="DLC"):
        text_to_frame("< send 20 2 0 ab 7 >")  # DLC does not match
    assert text_to_frame("< echo >") is None


def test_parse_host_port() -> None:
    assert parse_host_port("127.0.0.1:0") == ("127.0.0.1", 0)
    with pytest.raises(SocketcandError, match="HOST:PORT"):
        parse_host_port("nope")
    with pytest.raises(SocketcandError, match=r"0\.\.65535"):
        parse_host_port("localhost:70000")


def test_stop_is_idempotent_and_refuses_a_taken_port() -> None:
    hub = can.Bus(interface="virtual", channel="socketcand-port-test")
    try:
        with SocketcandServer(hub, port=0) as first:
            port = first.port
            with pytest.raises(SocketcandError, match="listen"):
                SocketcandServer(hub, port=port).start()
        first.stop()
    finally:
        hub.shutdown()
