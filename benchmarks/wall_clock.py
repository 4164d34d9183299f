"""The timing targets that depend on the wall clock, measured side by side in one run.

    .venv/bin/python benchmarks/wall_clock.py [--burners N]

The default test suite asserts drive time, event order and counts only (it must hold on
a busy machine); how fast the bench reacts in wall time is measured here instead, each
figure as a ratio to its target (below 1 meets it):

* signal to disable: SIGINT to ``bench run --clock realtime`` (embedded physics drive),
  to the Control(DISABLE) frame's log time in the recording; target 100 ms (issue 7);
* realtime silence: SIGKILL of ``virtual-hw serve --socketcand --clock realtime`` while a
  realtime client advances, to the client's DriverError; target its telemetry timeout
  (0.3 s here) plus one 50 ms poll;
* realtime pacing: drive time the embedded realtime actuator covers per wall second
  (target 1; a ratio here is target / measured, so below 1 is ahead -- never expected);
* lockstep answers: the slowest wall time of one 100 ms grant, to the client's 10 s
  backstop for a hung drive (issue 14: the margin that keeps lockstep off the wall clock).

With ``--burners N`` every figure is measured twice, quiet and with N CPU-bound
processes (``while 1: pass``, killed at the end), printed side by side.
"""

from __future__ import annotations

import argparse
import contextlib
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can

from bench.recording.reader import Recording
from drivers.client import LOCKSTEP_BACKSTOP_S, DriveClient
from drivers.errors import DriverError
from drivers.protocol import ControlRequest
from virtual_hw.embedded import start_embedded
from virtual_hw.ideal_model import build_ideal_drive

BIN = Path(sys.executable).parent
DISABLE_TARGET_S = 0.100
SILENCE_TIMEOUT_S = 0.3
POLL_S = 0.05
BURNER_LIMIT_S = 900


def _tool(name: str) -> list[str]:
    script = BIN / name
    if script.exists():
        return [str(script)]
    module = {"bench": "bench", "virtual-hw": "virtual_hw.cli"}[name]
    return [sys.executable, "-m", module]


def signal_to_disable_s() -> float:
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.Popen([*_tool("bench"), "run", "--clock", "realtime", "--procedure",
                                 "phase_step", "--out", tmp, "--report", "json"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        assert proc.stderr is not None
        try:
            for line in proc.stderr:
                if "procedure 1/1 phase_step" in line:
                    break
            time.sleep(1.5)
            signalled = time.time()
            proc.send_signal(signal.SIGINT)
            proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        (path,) = Path(tmp).glob("*.mcap")
        with Recording.open(path) as rec:
            control = rec.signals("Control")
            disables = [int(t) for r, t in zip(control["Request"], control.log_time_ns,
                                                strict=True) if int(r) == ControlRequest.DISABLE]
        return disables[0] / 1e9 - signalled


def realtime_silence_s() -> float:
    proc = subprocess.Popen([*_tool("virtual-hw"), "serve", "--socketcand", "127.0.0.1:0",
                             "--clock", "realtime", "--model", "ideal"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        match = None
        while match is None:
            line = proc.stdout.readline()
            if not line:
                raise RuntimeError("virtual-hw serve exited early")
            match = re.search(r"socketcand://([\d.]+):(\d+)", line)
        threading.Thread(target=proc.stdout.read, daemon=True).start()  # keep draining
        with can.Bus(interface="socketcand", host=match.group(1), port=int(match.group(2)),
                     channel="vcan0") as bus, \
                DriveClient(bus, clock="realtime", telemetry_timeout_s=SILENCE_TIMEOUT_S) as client:
            client.advance_until(client.drive_time_us + 200_000)
            killed: list[float] = []
            threading.Timer(0.5, lambda: (proc.kill(), killed.append(time.monotonic()))).start()
            with contextlib.suppress(DriverError):
                client.advance_until(client.drive_time_us + 60_000_000)
            return time.monotonic() - killed[0]
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def realtime_pace() -> float:
    with start_embedded(build_ideal_drive, clock="realtime") as actuator, \
            actuator.open_bus() as bus, \
            DriveClient(bus, clock="realtime") as client:
        start_us = client.advance_until(1)
        started = time.monotonic()
        reached = client.advance_until(start_us + 2_000_000)
        return (reached - start_us) / 1e6 / (time.monotonic() - started)


def slowest_grant_s() -> float:
    with start_embedded(build_ideal_drive, clock="lockstep") as actuator, \
            actuator.open_bus() as bus, \
            DriveClient(bus, clock="lockstep") as client:
        client.enable()
        client.set_force(800.0, 21.5, 0.0)
        slowest = 0.0
        for _ in range(50):
            started = time.monotonic()
            client.advance_until(client.drive_time_us + 100_000)
            slowest = max(slowest, time.monotonic() - started)
        return slowest


FIGURES: list[tuple[str, Callable[[], float], Callable[[float], float], str]] = [
    ("signal to disable", signal_to_disable_s, lambda v: v / DISABLE_TARGET_S,
     f"target {DISABLE_TARGET_S * 1e3:.0f} ms"),
    ("realtime silence detected", realtime_silence_s,
     lambda v: v / (SILENCE_TIMEOUT_S + POLL_S), f"target {SILENCE_TIMEOUT_S:g} s + one poll"),
    ("realtime pace (drive s / wall s)", realtime_pace, lambda v: 1.0 / v if v else 0.0,
     "target 1"),
    ("slowest lockstep grant", slowest_grant_s, lambda v: v / LOCKSTEP_BACKSTOP_S,
     f"backstop {LOCKSTEP_BACKSTOP_S:g} s"),
]


@contextlib.contextmanager
def burners(count: int) -> Iterator[None]:
    loop = (f"import time\nend = time.monotonic() + {BURNER_LIMIT_S}\n"
            "while time.monotonic() < end: pass\n")
    procs = [subprocess.Popen([sys.executable, "-c", loop]) for _ in range(count)]
    try:
        yield
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--burners", type=int, default=0, help="also measure with N CPU burners")
    args = parser.parse_args()
    loads = [0] + ([args.burners] if args.burners > 0 else [])
    results: dict[int, list[float]] = {}
    for load in loads:
        with burners(load):
            results[load] = [measure() for _, measure, _, _ in FIGURES]
    header = "".join(f" | {'quiet' if n == 0 else f'{n} burners':>22}" for n in loads)
    print(f"{'figure':34}{header} | target")
    for k, (name, _, ratio, target) in enumerate(FIGURES):
        cells = "".join(f" | {results[n][k]:9.4f} (ratio {ratio(results[n][k]):5.3f})"
                        for n in loads)
        print(f"{name:34}{cells} | {target}")


if __name__ == "__main__":
    main()
