"""Command limits of a campaign: checked up front, station limits on the virtual drive,
and the safe state waited for after a refused command.

* Every command the selected procedures will send is checked against the limits the
  bench uses before anything is opened: a plan outside them is a usage error (exit 2)
  naming the procedure, the parameter, the range and the value; nothing is recorded
  and no frame reaches the bus.
* With the embedded virtual actuator a station file's [limits] are the bench's (the
  actuator keeps its own eccentric moment): a station that allows more than the virtual
  actuator can make gets the drive's refusal in the report.
* After such a refusal (lockstep) the bench waits for a DriveStatus stamped after the
  disable's applied time that says DISABLED before it ends the run.
"""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import can
import pytest
from click.testing import CliRunner, Result

from bench.campaign import check_planned_commands
from bench.campaign_run import reached_safe_state
from bench.cli import cli
from bench.errors import UsageError
from bench.exit_codes import ExitCode
from bench.recording.reader import Recording
from drivers.drive_records import DriveStatusValues
from drivers.limits import CommandLimits
from drivers.protocol import DriveState, Strategy
from procedures.registry import get_procedure, procedure_names


def invoke(*args: str) -> Result:
    return CliRunner().invoke(cli, ["run", *args], catch_exceptions=False)


def station(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "station.toml"
    path.write_text('station_id = "rig-7"\n' + text)
    return path


@pytest.mark.parametrize(("limits", "procedure", "words"), [
    ("frequency_max_hz = 22.0", "frequency_step",
     ["procedure frequency_step", "base_frequency_hz + step_hz", "19..22 Hz", "22.5 Hz"]),
    ("eccentric_moment_kg_m = 0.01", "amplitude_step",
     ["procedure amplitude_step", "base_amplitude_n + step_n", "0..730.0 N", "but got 800 N"]),
    ("frequency_min_hz = 20.0", "frequency_accuracy",
     ["procedure frequency_accuracy", "frequencies_hz[0]", "20..23 Hz", "19 Hz"]),
], ids=["frequency-band", "amplitude", "band-point"])
def test_a_plan_outside_the_station_limits_is_refused_before_anything_runs(
        tmp_path: Path, limits: str, procedure: str, words: list[str]) -> None:
    out = tmp_path / "logs"
    result = invoke("--station", str(station(tmp_path, f"[limits]\n{limits}\n")),
                    "--procedure", procedure, "--out", str(out))
    assert result.exit_code == ExitCode.USAGE, result.output
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, result.stderr
    for word in words:
        assert word in errors[0], (word, errors[0])
    assert "Traceback" not in result.output
    assert not out.exists() or not any(out.iterdir()), "nothing recorded"


def test_a_refused_plan_sends_nothing_on_a_bus(tmp_path: Path) -> None:
    channel = f"limits-{uuid.uuid4().hex}"
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        result = invoke("--station", str(station(tmp_path, "[limits]\nfrequency_max_hz = 22.0\n")),
                        "--interface", "virtual", "--channel", channel,
                        "--procedure", "frequency_step", "--out", str(tmp_path / "logs"))
        assert result.exit_code == ExitCode.USAGE, result.output
        assert "frequency_step" in result.stderr
        assert listener.recv(0.3) is None, "no frame on the bus"
    finally:
        listener.shutdown()


def test_every_procedure_lists_the_commands_its_schedule_sends() -> None:
    """planned_commands() equals what run() sends (recorded by a scripted client)."""
    for name in procedure_names():
        procedure = get_procedure(name)
        sent = _commands_sent_by(procedure)
        planned = [c.values for c in procedure.planned_commands()]
        assert planned == sent, name
        for command in procedure.planned_commands():
            assert command.sources.get("frequency"), (name, command)
            assert 0.0 <= command.phase_deg < 360.0


def test_the_packaged_plan_passes_the_nominal_limits_and_a_tighter_one_does_not() -> None:
    procedures = [get_procedure(n) for n in procedure_names()]
    check_planned_commands(procedures, CommandLimits())  # the Table 4 campaign is commandable
    with pytest.raises(UsageError, match=r"procedure phase_step: parameter amplitude_n .*"
                                         r"but got 800 N"):
        check_planned_commands([get_procedure("phase_step")],
                               CommandLimits(eccentric_moment_kg_m=0.005))


def test_station_limits_apply_to_the_virtual_drive_which_refuses_what_it_cannot_make(
        tmp_path: Path) -> None:
    # the station allows the nominal 4 m r w^2 (1460 N at 21.5 Hz); the virtual actuator
    # has half the eccentric mass (730 N): the bench sends 800 N, the drive refuses it
    out = tmp_path / "logs"
    result = invoke("--station", str(station(tmp_path, "")), "--procedure", "phase_step",
                    "--virtual-set", "load.eccentric_mass_kg=0.2", "--report", "json",
                    "--out", str(out))
    assert result.exit_code == ExitCode.ERROR, result.output
    assert "AMPLITUDE_OUT_OF_RANGE" in result.stderr, result.stderr
    (report,) = out.glob("*.json")
    record = json.loads(report.read_text())
    assert record["outcome"] == "ERROR"
    assert "refused" in record["reason"] and "AMPLITUDE_OUT_OF_RANGE" in record["reason"]
    (path,) = out.glob("*.mcap")
    with Recording.open(path) as rec:
        limits = json.loads(rec.metadata["run"]["limits"])
        assert limits["eccentric_moment_kg_m"] == pytest.approx(0.02, abs=1e-12)
        disable = [e for e in rec.events("command_ack") if e.fields["purpose"] == "disable"]
        assert len(disable) == 1
        disabled_at = int(disable[0].fields["applied_time_us"])
        (run_end,) = rec.events("run_end")
        status = rec.signals("DriveStatus")
        before_end = status.log_time_ns <= run_end.log_time_ns
        stamped = status.drive_time_us[before_end]
        states = status["State"][before_end]
        after = stamped > disabled_at
        # the safe state was seen in a status from after the disable, before run_end
        assert after.any(), (disabled_at, stamped[-3:].tolist())
        assert int(states[after][-1]) == DriveState.DISABLED
        assert run_end.drive_time_us is not None and run_end.drive_time_us > disabled_at


@pytest.mark.parametrize(("state", "stamped_us", "expected"), [
    (DriveState.DISABLED, 20_000, False),  # from before / at the disable: not proof
    (DriveState.DISABLED, 40_000, True),
    (DriveState.FAULT, 40_000, True),
    (DriveState.STOPPING, 40_000, False),
])
def test_only_a_status_after_the_disable_counts_as_the_safe_state(
        state: DriveState, stamped_us: int, expected: bool) -> None:
    status = DriveStatusValues(state=state, strategy=Strategy.CROSS_COUPLED, fault_bits=0,
                               last_sequence=0, drive_time_us=stamped_us)
    assert reached_safe_state(status, 20_000) is expected
    assert reached_safe_state(None, 20_000) is False


class _ScriptedClient:
    """Just enough of a DriveClient for a schedule: applies every command at once."""

    def __init__(self) -> None:
        self.drive_time_us = 0
        self.sent: list[tuple[float, float, float]] = []
        self.status = DriveStatusValues(state=DriveState.RUNNING,
                                        strategy=Strategy.CROSS_COUPLED, fault_bits=0,
                                        last_sequence=0, drive_time_us=0)

    def advance_until(self, drive_time_us: int, **_: object) -> int:
        self.drive_time_us = max(self.drive_time_us, drive_time_us)
        return self.drive_time_us

    def command_force(self, amplitude_n: float, frequency_hz: float, phase_deg: float) -> int:
        self.sent.append((float(amplitude_n), float(frequency_hz), float(phase_deg)))
        return len(self.sent)

    def wait_ack(self, sequence: int, **_: object) -> object:
        from drivers.drive_records import Ack
        from drivers.protocol import CommandKind, CommandResult

        return Ack(sequence, CommandKind.FORCE, CommandResult.APPLIED, self.drive_time_us)


def _commands_sent_by(procedure: object) -> list[tuple[float, float, float]]:
    from procedures.procedure import ProcedureContext

    client = _ScriptedClient()
    procedure.run(ProcedureContext(client=client, event=lambda *a, **k: None))  # type: ignore[attr-defined]
    return client.sent
