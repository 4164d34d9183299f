"""Telemetry stops in the middle of a procedure: detected in bounded time, data kept.

Three ways the telemetry can stop:

* the drive stops answering (LinkDefects.stop_answering_at_s) during a lockstep run:
  the client raises TelemetryTimeout within ``telemetry_timeout_s`` (+ one poll);
* only the telemetry drops out (DriveStatus keeps coming) inside a measured span: the
  run goes on, and the scorer turns the measurements of that span into ERROR;
* the ``virtual-hw serve --socketcand`` process is killed while the client advances
  in realtime across processes: the client raises a DriverError within the bound.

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
    FrameTap,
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
from drivers.client import DriveClient
from drivers.errors import DriverError, TelemetryTimeout
from drivers.protocol import ControlRequest
from procedures.registry import get_procedure
from procedures.results import Outcome
from procedures.scoring import score_recording
from procedures.spec import load_spec
from virtual_hw.ideal_model import build_ideal_drive
from virtual_hw.interface import LinkDefects

TELEMETRY_TIMEOUT_S = 0.3
POLL_S = 0.05  # drivers.client._WAIT_POLL_S: waits wake this often to look at the clock
# + scheduling slack: the suite shares 2 cores with the in-process node and recorder
DETECTION_BOUND_S = TELEMETRY_TIMEOUT_S + 2 * POLL_S + 0.4
SILENT_AT_US = 4_000_000  # inside phase_step's observation (step applied at 3.04 s)


def force_times(path: Path) -> np.ndarray:
    with Recording.open(path) as rec:
        assert not rec.truncated
        return np.asarray(rec.signals("TelemetryForce").drive_time_us)


def test_drive_that_stops_answering_is_detected_within_the_timeout(tmp_path: Path) -> None:
    path = tmp_path / "silent.mcap"
    tap = FrameTap()
    defects = LinkDefects(stop_answering_at_s=SILENT_AT_US / 1e6)
    with rig(build_ideal_drive(), link_defects=defects,
             client_kwargs={"telemetry_timeout_s": TELEMETRY_TIMEOUT_S}) as r:
        r.client.add_listener(tap)
        with Recorder(path) as recorder:
            r.client.add_listener(recorder)
            with pytest.raises(TelemetryTimeout, match="no telemetry from the drive") as info:
                run_procedures(r.client, recorder, [get_procedure("phase_step")])
            detected = time.time()
            recorder.event("abort", drive_time_us=r.client.drive_time_us, reason=str(info.value))
            r.client.remove_listener(recorder)
    last_rx = max(m.timestamp for m in tap.frames if m.is_rx)
    assert 0 < detected - last_rx <= DETECTION_BOUND_S, detected - last_rx
    # the recording is complete up to the loss: 1 ms samples without a hole
    t = force_times(path)
    assert t[-1] == SILENT_AT_US - 1_000
    assert np.all(np.diff(t) == 1_000)
    assert t[0] == 1_000
    scored = score_recording(path, load_spec())
    assert "aborted" in scored.reason and "no telemetry" in scored.reason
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
    assert int(gaps.max()) == 101_000 and int(np.count_nonzero(gaps != 1_000)) == 1
    scored = score_recording(path, load_spec())
    for m in (m for p in scored.procedures for m in p.measurements):
        assert m.outcome is Outcome.ERROR, m
        assert "gap" in m.reason and "force telemetry" in m.reason, m.reason


def test_killed_virtual_hw_process_is_detected_across_processes(tmp_path: Path) -> None:
    """Realtime over socketcand: SIGKILL the drive process while the client waits."""
    path = tmp_path / "killed.mcap"
    tap = FrameTap()
    with serve_socketcand("--clock", "realtime", "--model", "ideal") as served:
        bus = served.bus()
        try:
            client = DriveClient(bus, clock="realtime", telemetry_timeout_s=TELEMETRY_TIMEOUT_S)
            with client, Recorder(path) as recorder:
                client.add_listener(tap)
                client.add_listener(recorder)
                client.advance_until(client.drive_time_us + 50_000)
                client.enable()
                client.set_force(800.0, 21.5, 0.0)
                start_us = client.drive_time_us
                killed_at: list[float] = []

                def kill() -> None:
                    time.sleep(0.5)
                    served.process.kill()
                    killed_at.append(time.time())

                killer = threading.Thread(target=kill)
                killer.start()
                try:
                    with pytest.raises(DriverError):
                        client.advance_until(start_us + 30_000_000)
                    detected = time.time()
                finally:
                    killer.join()
                client.remove_listener(recorder)
        finally:
            bus.shutdown()
    served.process.wait(5)
    last_rx = max(m.timestamp for m in tap.frames if m.is_rx)
    assert last_rx <= killed_at[0] + 0.05
    assert 0 < detected - killed_at[0] <= DETECTION_BOUND_S, detected - killed_at[0]
    t = force_times(path)
    assert t[-1] >= start_us + 400_000  # it ran ~0.5 s after the command
    assert np.all(np.diff(t) == 1_000), "TCP loses nothing: contiguous up to the kill"


def test_bench_run_with_a_silent_drive_stops_safely_and_reports_error(tmp_path: Path) -> None:
    """`bench run`: the drive goes silent at 3.5 s: abort, disable frame sent, ERROR."""
    proc = bench_run(tmp_path, "--procedure", "phase_step",
                     "--virtual-set", "defects.stop_answering_at_s=3.5")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == ExitCode.ERROR, err
    assert "TelemetryTimeout: no telemetry from the drive for 0.5 s" in err
    assert "could not disable the drive" in err  # it is silent: no acknowledgement
    path = only(sorted(tmp_path.glob("*.mcap")))
    with Recording.open(path) as rec:
        assert not rec.truncated
        abort = rec.events("abort")[0]
        disables = [c for c in control_frames(rec) if c.request == ControlRequest.DISABLE]
        assert disables and disables[0].log_time_s * 1e9 >= abort.log_time_ns - 1e6
        # detection: the abort is logged within the timeout (+ poll) after the last frame
        last_rx = max(m.timestamp for m in rec.frames() if m.is_rx)
        assert 0 < abort.log_time_ns / 1e9 - last_rx <= 0.5 + DETECTION_BOUND_S
        t = rec.signals("TelemetryForce").drive_time_us
        assert t[-1] == 3_499_000 and np.all(np.diff(t) == 1_000)
    report = json.loads(only(sorted(tmp_path.glob("*.json"))).read_text())
    assert report["outcome"] == "ERROR" and "TelemetryTimeout" in report["reason"]
