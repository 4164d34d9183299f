"""Telemetry stops in the middle of a procedure: detected, said in drive time, data kept.

Ways the telemetry can stop:

* the drive stops answering (LinkDefects.stop_answering_at_s) during a lockstep run:
  the grant that crosses the silence stays unanswered and the client raises
  TelemetryTimeout naming that grant and the last drive time (the wall clock only bounds
  the wait, as a backstop for a hung process);
* only the telemetry drops out (DriveStatus keeps coming): a short dropout inside a
  measured span lets the run go on and the scorer turns the measurements of that span
  into ERROR; one longer than the telemetry timeout *of drive time* stops a lockstep run
  with TelemetryTimeout at a drive time fixed by the defect;
* the ``virtual-hw serve --socketcand`` process is killed while the client advances
  in realtime across processes: the client raises a DriverError (realtime keeps its
  wall-clock telemetry timeout; how fast is measured by benchmarks/detection.py).

In each case the recording holds every sample up to the loss, without gaps.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rel_support import (
    bench_run,
    control_frames,
    only,
    rig,
    run_procedures,
    serve_socketcand,
)

from bench.exit_codes import ExitCode
from bench.recording.reader import Recording
from bench.recording.writer import Recorder
from bench.scored_recording import score_file
from drivers.client import DriveClient
from drivers.errors import DriverError, TelemetryTimeout
from drivers.protocol import ControlRequest
from procedures.registry import get_procedure
from procedures.results import Outcome
from procedures.spec import load_spec
from virtual_hw.ideal_model import build_ideal_drive
from virtual_hw.interface import LinkDefects

TELEMETRY_TIMEOUT_S = 0.3
# lockstep: nothing answers after the silence, so the backstop only has to outlast a loaded
# machine's answers to the grants before it (the default, 10 s, in the bench run test)
BACKSTOP_S = 5.0
SILENT_AT_US = 4_000_000  # inside phase_step's observation (step applied at 3.04 s)


def force_times(path: Path) -> np.ndarray:
    with Recording.open(path) as rec:
        assert not rec.truncated
        return np.asarray(rec.signals("TelemetryForce").drive_time_us)


def test_drive_that_stops_answering_is_detected_at_the_grant_it_leaves_unanswered(
        tmp_path: Path) -> None:
    path = tmp_path / "silent.mcap"
    defects = LinkDefects(stop_answering_at_s=SILENT_AT_US / 1e6)
    kwargs = {"telemetry_timeout_s": TELEMETRY_TIMEOUT_S, "lockstep_backstop_s": BACKSTOP_S}
    with rig(build_ideal_drive(), link_defects=defects, client_kwargs=kwargs) as r, \
            Recorder(path) as recorder:
        r.client.add_listener(recorder)
        with pytest.raises(TelemetryTimeout) as info:
            run_procedures(r.client, recorder, [get_procedure("phase_step")])
        detected_at = r.client.drive_time_us
        recorder.event("abort", drive_time_us=detected_at, reason=str(info.value))
        r.client.remove_listener(recorder)
    assert detected_at == SILENT_AT_US - 1_000  # the last sample before the silence
    message = str(info.value)
    assert message.startswith("the drive did not answer the time grant to drive time ")
    assert message.endswith(f"nothing valid received for {BACKSTOP_S:g} s of wall time "
                            "(last drive time 3.999000 s)")
    # the recording is complete up to the loss: 1 ms samples without a hole
    t = force_times(path)
    assert t[-1] == SILENT_AT_US - 1_000
    assert np.all(np.diff(t) == 1_000)
    assert t[0] == 1_000
    scored = score_file(path, load_spec())
    assert "aborted" in scored.reason and "did not answer the time grant" in scored.reason
    for proc in scored.procedures:
        assert "TelemetryTimeout" in proc.reason
        for m in proc.measurements:
            assert m.outcome is Outcome.ERROR and "TelemetryTimeout" in m.reason


def test_telemetry_dropout_in_a_span_makes_its_measurements_error(tmp_path: Path) -> None:
    path = tmp_path / "dropout.mcap"
    # 100 ms without telemetry 1.5 s after the step: inside both measured spans
    defects = LinkDefects(dropout_start_s=4.54, dropout_duration_s=0.1)
    with rig(build_ideal_drive(), link_defects=defects) as r, Recorder(path) as recorder:
        r.client.add_listener(recorder)
        run_procedures(r.client, recorder, [get_procedure("phase_step")])
        r.client.remove_listener(recorder)
        dropped = r.node.frames_dropped
    assert dropped == 100 + 100 + 10 + 10  # force, position (1 ms), speed, current (10 ms)
    t = force_times(path)
    gaps = np.diff(t)
    # 101 cycles on while the 4-bit counter moved by 5: the first frame after the hole is
    # refused as implausible (drivers/plausibility.py), the second resynchronises
    assert int(gaps.max()) == 102_000 and int(np.count_nonzero(gaps != 1_000)) == 1
    scored = score_file(path, load_spec())
    for m in (m for p in scored.procedures for m in p.measurements):
        assert m.outcome is Outcome.ERROR, m
        assert "gap" in m.reason and "force telemetry" in m.reason, m.reason


def test_killed_virtual_hw_process_is_detected_across_processes(tmp_path: Path) -> None:
    """Realtime over socketcand: SIGKILL the drive process while the client waits."""
    path = tmp_path / "killed.mcap"
    with serve_socketcand("--clock", "realtime", "--model", "ideal") as served:
        bus = served.bus()
        try:
            client = DriveClient(bus, clock="realtime", telemetry_timeout_s=TELEMETRY_TIMEOUT_S)
            with client, Recorder(path) as recorder:
                client.add_listener(recorder)
                client.advance_until(client.drive_time_us + 50_000)
                client.enable()
                client.set_force(800.0, 21.5, 0.0)
                start_us = client.drive_time_us

                def kill() -> None:
                    time.sleep(0.5)
                    served.process.kill()

                killer = threading.Thread(target=kill)
                killer.start()
                try:
                    with pytest.raises(DriverError) as info:
                        client.advance_until(start_us + 30_000_000)
                    stopped_at = client.drive_time_us
                finally:
                    killer.join()
                client.remove_listener(recorder)
        finally:
            bus.shutdown()
    served.process.wait(5)
    assert "no telemetry from the drive for 0.3 s" in str(info.value) \
        or "CAN bus" in str(info.value), info.value
    assert start_us < stopped_at < start_us + 30_000_000  # it ran on, then stopped
    t = force_times(path)
    assert t[-1] == stopped_at  # the client stopped at the last sample it was sent
    assert t[-1] > start_us
    assert np.all(np.diff(t) == 1_000), "TCP loses nothing: contiguous up to the kill"


SILENT = ("defects.stop_answering_at_s=3.5",)
DROPOUT = ("defects.dropout_start_s=3.5", "defects.dropout_duration_s=inf")


@pytest.mark.parametrize(("defects", "reason", "disabled"), [
    (SILENT, "TelemetryTimeout: the drive did not answer the time grant to drive time "
             "3.540000 s: nothing valid received for 10 s of wall time (last drive time "
             "3.499000 s)", False),
    (DROPOUT, "TelemetryTimeout: no telemetry from the drive for 0.5 s of drive time (none "
              "since drive time 3.499000 s; drive time now 4.040000 s)", True),
], ids=["silent", "dropout"])
def test_bench_run_with_a_drive_gone_quiet_stops_safely_and_reports_error(
        tmp_path: Path, defects: tuple[str, ...], reason: str, disabled: bool) -> None:
    """`bench run`, lockstep: the drive goes silent, or only its telemetry stops, at 3.5 s:
    abort with the drive time, disable frame sent, ERROR."""
    args = [arg for item in defects for arg in ("--virtual-set", item)]
    proc = bench_run(tmp_path, "--procedure", "phase_step", *args)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == ExitCode.ERROR, err
    assert reason in err
    # silent: no acknowledgement (the client, having waited out the backstop once, waits
    # only the ack timeout); telemetry loss: the drive still answers commands
    assert ("could not disable the drive" in err) is not disabled, err
    path = only(sorted(tmp_path.glob("*.mcap")))
    with Recording.open(path) as rec:
        assert not rec.truncated
        abort = only(rec.events("abort"))
        assert reason in abort.fields["reason"]
        assert abort.drive_time_us == (3_499_000 if not disabled else 4_040_000)
        disables = [c for c in control_frames(rec) if c.request == ControlRequest.DISABLE]
        assert disables and disables[0].log_time_s * 1e9 >= abort.log_time_ns - 1e6
        t = rec.signals("TelemetryForce").drive_time_us
        assert t[-1] == 3_499_000 and np.all(np.diff(t) == 1_000)
    report = json.loads(only(sorted(tmp_path.glob("*.json"))).read_text())
    assert report["outcome"] == "ERROR" and reason in report["reason"]
