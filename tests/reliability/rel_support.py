"""Rigs of the reliability tests: a drive on a virtual bus, frame injection, subprocesses.

Not a test module (no ``test_`` prefix); imported by tests/reliability/test_rel_*.py.
Everything is real: python-can virtual buses, the VirtualActuatorNode, the DriveClient,
the Recorder writing MCAP, and ``virtual-hw serve`` / ``bench`` as subprocesses.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from drivers.client import DriveClient
from drivers.codec import Codec
from drivers.protocol import Strategy
from procedures.procedure import Procedure, ProcedureContext
from virtual_hw.interface import DriveModel, LinkDefects
from virtual_hw.node import VirtualActuatorNode

PROJECT_ROOT = Path(__file__).resolve().parents[2]
VENV_BIN = Path(sys.executable).parent
CODEC = Codec()


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@dataclass
class Rig:
    """A drive node and a bench client on one private virtual channel, plus an injector."""

    channel: str
    node: VirtualActuatorNode
    client: DriveClient
    injector: can.BusABC  # a third endpoint: frames sent here reach client and node


@contextlib.contextmanager
def rig(model: DriveModel, *, clock: str = "lockstep",
        link_defects: LinkDefects | None = None,
        client_kwargs: dict[str, Any] | None = None,
        client_class: type[DriveClient] = DriveClient,
        start_node: bool = True) -> Iterator[Rig]:
    """``start_node=False``: the caller starts ``rig.node`` (e.g. after attaching a recorder,
    so that every frame the drive sends is recorded)."""
    channel = f"reliability-{uuid.uuid4().hex}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    node = VirtualActuatorNode(buses[0], model, clock=clock,  # type: ignore[arg-type]
                               link_defects=link_defects or LinkDefects())
    client = client_class(buses[1], clock=clock, **(client_kwargs or {}))  # type: ignore[arg-type]
    try:
        if start_node:
            node.start()
        client.start()
        yield Rig(channel, node, client, buses[2])
    finally:
        client.close()
        node.stop()
        for bus in buses:
            bus.shutdown()


def run_procedures(client: DriveClient, recorder: Any, procedures: Sequence[Procedure], *,
                   strategy: Strategy = Strategy.CROSS_COUPLED, finish_run: bool = True) -> None:
    """Select the strategy, then run ``procedures`` with run_start/run_end events."""
    client.advance_until(client.drive_time_us + 20_000)
    client.select_strategy(strategy)
    recorder.event("run_start", drive_time_us=client.drive_time_us,
                   procedures=[p.name for p in procedures])
    ctx = ProcedureContext(client=client, event=recorder.event)
    for procedure in procedures:
        procedure.run(ctx)
    if finish_run:
        recorder.event("run_end", drive_time_us=client.drive_time_us)


class FrameTap(can.Listener):
    """Keeps every frame the client sees (both directions), with a hook per frame."""

    def __init__(self, hook: Callable[[can.Message], None] | None = None) -> None:
        self.frames: list[can.Message] = []
        self.hook = hook
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self.frames.append(msg)
        if self.hook is not None:
            self.hook(msg)

    def of(self, name: str, *, rx: bool = True) -> list[can.Message]:
        fid = CODEC.frame_id(name)
        with self._lock:
            return [m for m in self.frames
                    if m.arbitration_id == fid and m.is_rx == rx and not m.is_error_frame]


# -- subprocesses -------------------------------------------------------------
@dataclass
class Served:
    process: subprocess.Popen[str]
    host: str
    port: int
    output: list[str] = field(default_factory=list)

    def bus(self) -> can.BusABC:
        return can.Bus(interface="socketcand", host=self.host, port=self.port, channel="vcan0")


def tool(name: str) -> str:
    """Path of a console script of the project venv (``bench``, ``virtual-hw``)."""
    path = VENV_BIN / name
    return str(path) if path.exists() else name


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(PROJECT_ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


_LISTEN_RE = re.compile(r"socketcand://([\d.]+):(\d+)")


@contextlib.contextmanager
def serve_socketcand(*args: str, timeout_s: float = 20.0) -> Iterator[Served]:
    """``virtual-hw serve --socketcand 127.0.0.1:0 ARGS`` in a subprocess (stopped after)."""
    cmd = [tool("virtual-hw"), "serve", "--socketcand", "127.0.0.1:0", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=child_env(), cwd=PROJECT_ROOT)
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + timeout_s
        lines: list[str] = []
        match = None
        while match is None:
            line = proc.stdout.readline()
            if not line:
                raise RuntimeError(f"virtual-hw serve exited early: {''.join(lines)}")
            lines.append(line)
            match = _LISTEN_RE.search(line)
            if time.monotonic() > deadline:
                raise RuntimeError(f"virtual-hw serve did not start: {''.join(lines)}")
        served = Served(proc, match.group(1), int(match.group(2)), lines)
        # keep draining its output so it never blocks on a full pipe
        drain = threading.Thread(target=_drain, args=(proc, lines), daemon=True)
        drain.start()
        yield served
    finally:
        stop_process(proc)


def _drain(proc: subprocess.Popen[str], lines: list[str]) -> None:
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append(line)


def stop_process(proc: subprocess.Popen[Any], timeout_s: float = 5.0) -> None:
    """Stop a subprocess we started (SIGTERM, then SIGKILL) and reap it."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout_s)
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            with contextlib.suppress(Exception):
                stream.close()


# -- bench run outputs ----------------------------------------------------------
@dataclass(frozen=True)
class ControlFrame:
    log_time_s: float
    request: int
    sequence: int


def control_frames(recording: Any) -> list[ControlFrame]:
    """The Control frames the bench sent, from a recording's raw channel."""
    fid = CODEC.frame_id("Control")
    out = []
    for msg in recording.frames():
        if msg.arbitration_id == fid and not msg.is_rx and CODEC.check(fid, msg.data).usable:
            sig = CODEC.decode(fid, msg.data)
            out.append(ControlFrame(msg.timestamp, int(sig["Request"]), int(sig["Sequence"])))
    return out


def acks_of(recording: Any, sequence: int) -> list[int]:
    """Result codes of the drive's CommandStatus frames about Control ``sequence``."""
    status = recording.signals("CommandStatus")
    return [int(r) for s, k, r in zip(status["Sequence"], status["Kind"], status["Result"],
                                      strict=True) if int(s) == sequence and int(k) == 1]


def bench_run(out_dir: Path, *args: str, **popen: Any) -> subprocess.Popen[str]:
    """``bench run --out OUT_DIR --report json ARGS`` as a subprocess (stderr piped)."""
    cmd = [tool("bench"), "run", "--out", str(out_dir), "--report", "json", *args]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=child_env(), cwd=out_dir, **popen)


def wait_for_line(proc: subprocess.Popen[str], needle: str, timeout_s: float,
                  lines: list[str]) -> None:
    """Read the process's stderr until a line contains ``needle`` (collects the lines)."""
    assert proc.stderr is not None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            raise AssertionError(f"process ended before {needle!r}: {''.join(lines)}")
        lines.append(line)
        if needle in line:
            return
    raise AssertionError(f"no {needle!r} within {timeout_s} s: {''.join(lines)}")


def only(paths: list[Path]) -> Path:
    assert len(paths) == 1, paths
    return paths[0]


class InjectingRunner(DriveClient):
    """A DriveClient that calls planned actions once drive time passes their times.

    In lockstep the drive is idle whenever ``advance_until`` returns, so frames an
    action injects reach the client in a known order (before the next grant's frames).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.plan: list[tuple[int, Callable[[], None]]] = []

    def advance_until(self, drive_time_us: int, *, allow_fault: bool = False) -> int:
        now = super().advance_until(drive_time_us, allow_fault=allow_fault)
        self.plan.sort(key=lambda item: item[0])
        while self.plan and self.plan[0][0] <= now:
            _, action = self.plan.pop(0)
            action()
        return now


def drain(rig_: Rig, timeout_s: float = 5.0) -> dict[str, int]:
    """Stop the drive node and wait until the client has received every frame it sent."""
    rig_.node.stop()
    sent = dict(rig_.node.frames_sent)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        per = rig_.client.stats.per_message
        if all(sum(per.get(name, {}).values()) >= n for name, n in sent.items()):
            break
        time.sleep(0.02)
    return sent
