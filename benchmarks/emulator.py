"""Real-time factor of the full two-sided virtual actuator, compiled vs JIT disabled.

Runs, in one invocation, the nominal VirtualDrive (supervisor + loops + both
plants, production step from virtual_hw/nominal.toml) with the numba kernels
compiled, and the same model in a subprocess with NUMBA_DISABLE_JIT=1 (pure
Python) over a shorter simulated span; prints both real-time factors (simulated
seconds per wall second) and their ratio. Two ways of calling the model are
timed: one long block (the kernel's own speed) and blocks of 50 ms and of the CAN
node's chunk (virtual_hw/node.py MAX_ADVANCE_US, 100 ms: how the node calls it in
lockstep with the bench's default grant), including the supervisor's per-block planning.

    .venv/bin/python benchmarks/emulator.py [--seconds 5] [--python-seconds 0.05]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

TARGET_RTF = 500.0
WARM_UP_US = 50_000
BLOCK_MODES = {"blocks_50ms": 50_000, "blocks_node": 0}  # 0: the node's MAX_ADVANCE_US


def _timed_drive(mode: str, seconds: float) -> float:
    """Wall time of one run of ``mode`` over ``seconds`` of drive time."""
    from drivers.protocol import ControlRequest
    from virtual_hw.node import MAX_ADVANCE_US
    from virtual_hw.simulation import VirtualDrive

    span_us = round(seconds * 1e6)
    drive = VirtualDrive.from_file(overrides=["supervisor.watchdog_timeout_us=1000000000"])
    drive.control(int(ControlRequest.ENABLE), int(drive.strategy))
    drive.command_force(800.0, 21.5, 0.0)
    drive.advance(WARM_UP_US)  # compiles (or loads the numba cache) outside the timing
    start = time.perf_counter()
    if mode == "one_block":
        drive.advance(WARM_UP_US + span_us)
    else:
        block_us = BLOCK_MODES[mode] or MAX_ADVANCE_US
        while drive.time_us < WARM_UP_US + span_us:
            drive.advance(min(drive.time_us + block_us, WARM_UP_US + span_us))
    return time.perf_counter() - start


def measure(seconds: float, repeats: int) -> dict[str, float]:
    """Real-time factors (best of ``repeats``: the machine is shared) of one process."""
    from virtual_hw.parameters import load_config

    results = {mode: seconds / min(_timed_drive(mode, seconds) for _ in range(repeats))
               for mode in ("one_block", *BLOCK_MODES)}
    results["step_us"] = float(load_config().parameters.simulation.step_us)
    return results


def _run_pure_python(seconds: float) -> dict[str, float]:
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run(
        [sys.executable, __file__, "--worker", "--seconds", str(seconds), "--repeats", "1"],
        env=env, check=True, capture_output=True, text=True,
    )
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0,
                        help="simulated seconds for the compiled model (default 5)")
    parser.add_argument("--python-seconds", type=float, default=0.05,
                        help="simulated seconds for the JIT-disabled model (default 0.05)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="timed runs per mode; the best counts (default 3)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(measure(args.seconds, args.repeats)))
        return 0
    compiled = measure(args.seconds, args.repeats)
    python = _run_pure_python(args.python_seconds)
    print(f"virtual actuator, production step {compiled['step_us']:.0f} us, both sides")
    print(f"{'':24s}{'compiled':>12s}{'JIT disabled':>14s}{'ratio':>10s}")
    from virtual_hw.node import MAX_ADVANCE_US

    node_label = f"{MAX_ADVANCE_US // 1000} ms blocks (node)"
    for mode, label in (("one_block", "one long block"), ("blocks_50ms", "50 ms blocks"),
                        ("blocks_node", node_label)):
        c, p = compiled[mode], python[mode]
        print(f"{label:24s}{c:11.1f}x{p:13.3f}x{c / p:9.0f}x")
    print(f"simulated: {args.seconds:g} s compiled, {args.python_seconds:g} s JIT disabled")
    verdict = "meets" if compiled["one_block"] >= TARGET_RTF else "misses"
    print(f"target >= {TARGET_RTF:.0f}x real time (compiled, one block): {verdict}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    raise SystemExit(main())
