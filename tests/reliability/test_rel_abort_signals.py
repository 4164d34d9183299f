"""SIGINT / SIGTERM to ``bench run --clock realtime``: disable at once, finish, report aborted.

The bench runs phase_step on the embedded virtual actuator with the realtime clock
in a subprocess. Once the procedure runs, the test sends the signal and notes the
wall time; the recording's raw channel shows the bench's Control(DISABLE) frame after
it, before any other command (host clock of the same machine). How fast (the target:
under 100 ms) is a figure of a quiet machine, measured by benchmarks/wall_clock.py; the
test prints it.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest
from rel_support import acks_of, bench_run, control_frames, only, stop_process, wait_for_line

from bench.exit_codes import ExitCode
from bench.recording.reader import Recording
from drivers.protocol import CommandResult, ControlRequest

RUNNING_BEFORE_SIGNAL_S = 1.5  # into the spin-up / settle of phase_step
# The embedded realtime drive shares the bench's process: on a loaded machine its catch-up
# after a stall handles the heartbeats that came meanwhile at one drive time, so it may see
# more than 250 ms between them and fault (WATCHDOG) before the signal. The abort path
# under test does not depend on the watchdog, so it is set far out.
PATIENT_WATCHDOG = ("--virtual-set", "supervisor.watchdog_timeout_us=30000000")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_disables_the_drive_and_reports_aborted(tmp_path: Path, signum: int) -> None:
    proc = bench_run(tmp_path, "--clock", "realtime", "--procedure", "phase_step",
                     *PATIENT_WATCHDOG)
    lines: list[str] = []
    try:
        wait_for_line(proc, "procedure 1/1 phase_step", 60.0, lines)
        time.sleep(RUNNING_BEFORE_SIGNAL_S)
        signalled = time.time()
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        stop_process(proc)
        raise
    finally:
        if proc.poll() is None:
            stop_process(proc)
    stderr = "".join(lines) + err
    assert proc.returncode == ExitCode.ERROR, stderr
    name = signal.Signals(signum).name
    assert "ABORTED" in stderr and f"{name} received" in stderr
    assert "Traceback" not in stderr

    path = only(sorted(tmp_path.glob("*.mcap")))
    with Recording.open(path) as rec:
        assert not rec.truncated and not rec.warnings, rec.warnings
        disables = [c for c in control_frames(rec) if c.request == ControlRequest.DISABLE]
        assert len(disables) == 1
        delay = disables[0].log_time_s - signalled
        print(f"\n{name}: signal to disable frame {delay * 1e3:.1f} ms")
        assert delay > 0  # the disable answers the signal ...
        abort_ns = only(rec.events("abort")).log_time_ns
        sent_after = [c for c in control_frames(rec) if c.log_time_s >= signalled]
        forces_after = [t for t in rec.signals("ForceCommand").log_time_ns if t >= abort_ns]
        assert sent_after[0] == disables[0] and not forces_after  # ... and comes first
        assert CommandResult.APPLIED in acks_of(rec, disables[0].sequence)
        aborts = rec.events("abort")
        assert len(aborts) == 1 and name in aborts[0].fields["reason"]
        ends = rec.events("run_end")
        assert len(ends) == 1 and ends[0].fields["aborted"] is True
        assert len(rec.signals("TelemetryForce")) > 1000  # data up to the abort is kept

    report = json.loads(only(sorted(tmp_path.glob("*.json"))).read_text())
    assert report["outcome"] == "ERROR"
    assert "aborted" in report["reason"] and name in report["reason"]
    for procedure in report["procedures"]:
        for m in procedure["measurements"]:
            assert m["outcome"] == "ERROR" and name in m["reason"]
