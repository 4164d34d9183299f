"""The drive faults or refuses a command mid-campaign: safe state, the drive's reason reported.

* fault: the embedded virtual actuator with a stuck load encoder from 3.5 s drive time
  (``--virtual-set defects.stuck_encoder_*``) latches an ENCODER fault during phase_step;
* refusal: a drive served in another process whose eccentric moment is half the nominal
  (``--set load.eccentric_mass_kg=0.2``: 4 m r w^2 = 730 N at 21.5 Hz) refuses the 800 N
  start level that the bench's nominal limits allow (AMPLITUDE_OUT_OF_RANGE).

Both runs end with the bench's Control(DISABLE) frame on the bus after the abort event,
the drive's reason in the report, and exit code 3.
"""

from __future__ import annotations

import json
from pathlib import Path

from rel_support import acks_of, bench_run, control_frames, only, serve_socketcand

from bench.exit_codes import ExitCode
from bench.recording.reader import Recording
from drivers.protocol import CommandResult, ControlRequest, DriveState, FaultBit


def finished(proc_out: tuple[str, str], returncode: int) -> str:
    _, err = proc_out
    assert returncode == ExitCode.ERROR, err
    assert "Traceback" not in err
    return err


def check_safe_stop(tmp_path: Path, reason_words: tuple[str, ...]) -> Recording:
    path = only(sorted(tmp_path.glob("*.mcap")))
    rec = Recording.open(path)
    assert not rec.truncated
    aborts = rec.events("abort")
    assert len(aborts) == 1
    for word in reason_words:
        assert word in aborts[0].fields["reason"], aborts[0].fields
    disables = [c for c in control_frames(rec) if c.request == ControlRequest.DISABLE]
    assert disables, "the bench commanded the safe state"
    assert disables[-1].log_time_s * 1e9 >= aborts[0].log_time_ns - 1e6
    report = json.loads(only(sorted(tmp_path.glob("*.json"))).read_text())
    assert report["outcome"] == "ERROR"
    for word in reason_words:
        assert word in report["reason"], report["reason"]
    measurements = [m for p in report["procedures"] for m in p["measurements"]]
    assert measurements and all(m["outcome"] == "ERROR" for m in measurements)
    assert all(reason_words[0] in m["reason"] for m in measurements)
    return rec


def test_drive_fault_mid_procedure_stops_safely_with_the_fault_named(tmp_path: Path) -> None:
    proc = bench_run(tmp_path, "--procedure", "phase_step",
                     "--virtual-set", "defects.stuck_encoder_side=1",
                     "--virtual-set", "defects.stuck_encoder_from_s=3.5")
    err = finished(proc.communicate(timeout=120), proc.returncode)
    assert "DriveFault" in err and "encoder" in err, err
    rec = check_safe_stop(tmp_path, ("DriveFault", "encoder"))
    with rec:
        status = rec.signals("DriveStatus")
        assert int(status["State"][-1]) == DriveState.FAULT
        assert int(status["FaultBits"][-1]) & FaultBit.ENCODER
        fault_at = status.drive_time_us[int(list(status["State"]).index(DriveState.FAULT))]
        assert 3_500_000 <= fault_at <= 3_700_000


def test_drive_refusing_a_command_stops_safely_with_its_reason(tmp_path: Path) -> None:
    with serve_socketcand("--clock", "lockstep", "--model", "physics",
                          "--set", "load.eccentric_mass_kg=0.2") as served:
        proc = bench_run(tmp_path, "--interface", "socketcand", "--channel", "vcan0",
                         "--bus-kwarg", "host=127.0.0.1", "--bus-kwarg", f"port={served.port}",
                         "--clock", "lockstep", "--procedure", "phase_step")
        err = finished(proc.communicate(timeout=120), proc.returncode)
    assert "AMPLITUDE_OUT_OF_RANGE" in err, err
    rec = check_safe_stop(tmp_path, ("refused", "AMPLITUDE_OUT_OF_RANGE"))
    with rec:
        disable = [c for c in control_frames(rec) if c.request == ControlRequest.DISABLE][-1]
        assert CommandResult.APPLIED in acks_of(rec, disable.sequence)
