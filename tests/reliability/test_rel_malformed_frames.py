"""No frame, however malformed, stops or empties a recording (issue 12: items 2 and 13).

A frame whose CAN ID or DLC cannot be a CAN value (python-can does not check: a
socketcand peer's ``< send -1 0 >`` is ``arbitration_id=-1``) is recorded raw, counted
as rejected (unknown ID) and never decoded; the bench's socketcand server refuses such a
send with ``< error ... >`` and keeps serving. Through the real recorder (both workers),
the real server, and ``bench run`` over socketcand behind a TCP proxy that forwards
malformed frames as a socketcand server without checks would. Last: a socketcand server
killed mid-run gives one clean error, no python-can traceback.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from rel_support import bench_run, serve_socketcand, stop_process, wait_for_line

from bench.recording.frame_batch import OUT_OF_RANGE_ID
from bench.recording.reader import Recording
from bench.recording.writer import RECORDER_WORKERS, Recorder
from virtual_hw.socketcand_server import SocketcandServer

MALFORMED = (  # (arbitration_id, is_extended_id, data)
    (-1, False, b""),
    (1 << 40, True, b"\x01"),
    (0x2000_0000, True, b""),  # 30 bits
    (0x800, False, b"\x01\x02"),  # 12 bits in a standard frame
)


@pytest.mark.parametrize("worker", RECORDER_WORKERS)
def test_out_of_range_ids_are_recorded_raw_counted_and_never_stop_a_recording(
        worker: str, tmp_path: Path) -> None:
    path = tmp_path / "rogue.mcap"
    now = time.time()
    good = [can.Message(arbitration_id=0x123, data=bytes([k]), timestamp=now + k * 1e-3)
            for k in range(20)]
    bad = [can.Message(arbitration_id=i, is_extended_id=ext, data=d, timestamp=now + 0.05)
           for i, ext, d in MALFORMED]
    bad.append(can.Message(arbitration_id=0x124, data=b"", dlc=300, timestamp=now + 0.05))
    with Recorder(path, worker=worker) as recorder:
        recorder.on_messages_received(good[:10])
        for msg in bad:  # one at a time, as a bus hands them over
            recorder.on_message_received(msg)
        recorder.on_messages_received(good[10:])
    with Recording.open(path) as rec:
        assert rec.warnings == [] and not rec.truncated
        frames = list(rec.frames())
        stats = rec.frame_stats["rx"]
    assert len(frames) == len(good) + len(bad)  # everything before and after is kept
    ids = [m.arbitration_id for m in frames]
    assert ids[:10] == [0x123] * 10 and ids[-10:] == [0x123] * 10
    assert ids[10:15] == [OUT_OF_RANGE_ID, OUT_OF_RANGE_ID, 0x2000_0000, 0x800, 0x124]
    assert [bytes(m.data) for m in frames[10:14]] == [d for _, _, d in MALFORMED[:2]] + \
        [d for _, _, d in MALFORMED[2:]]  # the payload is kept raw
    assert stats.unknown_id == len(good) + len(bad) and stats.ok == 0  # none used


@contextlib.contextmanager
def _raw_client(port: int) -> Iterator[socket.socket]:
    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    try:
        assert _read_reply(sock) == "< hi >"
        sock.sendall(b"< open vcan0 >")
        assert _read_reply(sock) == "< ok >"
        sock.sendall(b"< rawmode >")
        assert _read_reply(sock) == "< ok >"
        yield sock
    finally:
        sock.close()


def _read_reply(sock: socket.socket) -> str:
    data = b""
    while not data.endswith(b">"):
        chunk = sock.recv(1)
        assert chunk, "the server closed the connection"
        data += chunk
    return data.decode("ascii").strip()


def test_the_socketcand_server_refuses_malformed_frames_and_keeps_serving() -> None:
    channel = f"rel-socketcand-{uuid.uuid4().hex[:8]}"
    hub = can.Bus(interface="virtual", channel=channel)
    node = can.Bus(interface="virtual", channel=channel)  # what the drive would see
    server = SocketcandServer(hub, port=0).start()
    try:
        with _raw_client(server.port) as sock:
            refused = ["< send -1 0 >", "< send 1FFFFFFFF 0 >", "< send 800 0 >",
                       "< send 123 9 1 2 3 4 5 6 7 8 9 >", "< send 123 1 zz >",
                       "< send 123 2 AA >", "< send +12 0 >"]
            for command in refused:
                sock.sendall(command.encode())
                reply = _read_reply(sock)
                assert reply.startswith("< error expected "), (command, reply)
            sock.sendall(b"< send 123 2 AA BB >")  # the same connection still works
            received = node.recv(timeout=5)
            assert received is not None and received.arbitration_id == 0x123
            assert bytes(received.data) == b"\xaa\xbb"
            assert node.recv(timeout=0.2) is None  # nothing refused reached the bus
            assert server.frames_refused == len(refused) and server.frames_from_clients == 1
            node.send(can.Message(arbitration_id=-1, data=b"", is_extended_id=False))
            node.send(can.Message(arbitration_id=0x321, data=b"\x01", is_extended_id=False))
            assert _read_reply(sock).startswith("< frame 321 ")  # the bad one not forwarded
            assert server.frames_refused == len(refused) + 1
    finally:
        server.stop()
        node.shutdown()
        hub.shutdown()


class _InjectingProxy:
    """A TCP proxy between ``bench run`` and a socketcand server that, after some traffic,
    puts malformed frame lines into the server-to-bench stream (at a frame boundary), as
    a socketcand server that forwards anything would."""

    INJECTED = b"< frame -01 1.000000  >< frame 1FFFFFFFF 1.000000 01 >< frame 800 1.000000 0102 >"

    def __init__(self, upstream_port: int) -> None:
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = int(self._listener.getsockname()[1])
        self._upstream_port = upstream_port
        self._lock = threading.Lock()
        self._chunks = 0
        self.injected = False
        self._sockets: list[socket.socket] = []
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        with contextlib.suppress(OSError):
            bench, _ = self._listener.accept()
            upstream = socket.create_connection(("127.0.0.1", self._upstream_port))
            self._sockets = [bench, upstream]
            back = threading.Thread(target=self._pump, args=(bench, upstream, False),
                                    daemon=True)
            back.start()
            self._pump(upstream, bench, True)

    def _pump(self, src: socket.socket, dst: socket.socket, inject: bool) -> None:
        with contextlib.suppress(OSError):
            while data := src.recv(65536):
                with self._lock:
                    dst.sendall(data)
                    if inject and data.endswith(b">"):
                        self._chunks += 1
                        if self._chunks == 20:
                            dst.sendall(self.INJECTED)
                            self.injected = True
        for sock in (src, dst):
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)

    def close(self) -> None:
        self._listener.close()
        for sock in self._sockets:
            sock.close()
        self._thread.join(5)


def test_bench_run_over_socketcand_records_and_counts_malformed_frames(tmp_path: Path) -> None:
    with serve_socketcand("--clock", "lockstep") as served:
        proxy = _InjectingProxy(served.port)
        try:
            proc = bench_run(tmp_path, "--interface", "socketcand", "--channel", "can0",
                             "--bus-kwarg", "host=127.0.0.1", "--bus-kwarg",
                             f"port={proxy.port}", "--clock", "lockstep",
                             "--procedure", "phase_step")
            _, err = proc.communicate(timeout=600)
        finally:
            proxy.close()
    assert proxy.injected
    assert proc.returncode == 0, err  # the run passes: no malformed frame stopped anything
    assert "out of bounds" not in err and "Traceback" not in err
    path = next(tmp_path.glob("*.mcap"))
    with Recording.open(path) as rec:
        assert rec.warnings == [] and not rec.truncated
        rx = rec.frame_stats["rx"]
        ids = [m.arbitration_id for m in rec.frames() if m.is_rx]
    print(f"\nmalformed frames through socketcand: recorded {len(ids)} rx frames, "
          f"unknown_id {rx.unknown_id}, ok {rx.ok}, lost {rx.lost}")
    assert rx.unknown_id == 3 and rx.lost == 0 and rx.ok > 10_000
    assert ids.count(OUT_OF_RANGE_ID) == 2  # -1 and 0x1FFFFFFFF (33 bits) do not fit 32 bits
    assert ids.count(0x800) == 1  # fits the raw record: kept as given


def test_a_killed_socketcand_server_gives_one_error_and_no_traceback(tmp_path: Path) -> None:
    with serve_socketcand() as served:  # realtime clock
        proc = bench_run(tmp_path, "--interface", "socketcand", "--channel", "can0",
                         "--bus-kwarg", "host=127.0.0.1", "--bus-kwarg", f"port={served.port}",
                         "--procedure", "phase_step")
        lines: list[str] = []
        try:
            wait_for_line(proc, "procedure 1/1", 120, lines)
            time.sleep(1.0)
            served.process.kill()
            _, rest = proc.communicate(timeout=120)
        finally:
            stop_process(proc)
    err = "".join(lines) + rest
    assert proc.returncode == 3, err
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
    assert "error: run 1 stopped early:" in err
