"""Run-side building blocks of a schedule: start level, hold, command, in drive time.

Everything here goes through the drive client (``advance_until``, ``command_force``,
``wait_ack``, ``enable``) and the recorder's ``event``; nothing here knows whether
the drive is hardware or the virtual actuator, or which clock it runs on.

A :class:`ScheduleSession` wraps one procedure run: it records procedure_start
(with the procedure's parameters) on entry and procedure_end on exit, and
records every command it sends (command_sent) and its acknowledgement
(command_ack, with the drive time the command took effect).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import TracebackType
from typing import Any

from drivers.protocol import CommandResult, DriveState
from procedures.errors import ProcedureError
from procedures.procedure import Procedure, ProcedureContext, Progress

US_PER_S = 1_000_000
HOLD_CHUNK_US = 100_000  # progress granularity while holding: 0.1 s of drive time
STATE_POLL_US = 20_000  # DriveStatus period (DBC: 20 ms): how often the state is looked at


class ScheduleAborted(ProcedureError, RuntimeError):
    """A schedule could not go on (a command was refused, the drive never ran)."""


@dataclass(frozen=True)
class AppliedAck:
    """What the drive answered to one command of the schedule."""

    sequence: int
    result: int
    applied_time_us: int


def seconds_to_us(seconds: float) -> int:
    return round(seconds * US_PER_S)


class ScheduleSession:
    """One procedure's run: events, commands and holds in drive time."""

    def __init__(self, ctx: ProcedureContext, procedure: Procedure, planned_s: float) -> None:
        self.ctx = ctx
        self.procedure = procedure
        self.planned_us = max(1, seconds_to_us(planned_s))
        self.start_us = 0
        self.step = "start"

    # -- context manager --------------------------------------------------
    def __enter__(self) -> ScheduleSession:
        self.start_us = int(self.ctx.client.drive_time_us)
        self.ctx.event(
            "procedure_start", drive_time_us=self.start_us, procedure=self.procedure.name,
            parameters=self.procedure.parameters_dict(),
            planned_s=self.planned_us / US_PER_S,
        )
        self._progress()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        fields: dict[str, Any] = {"procedure": self.procedure.name,
                                  "completed": exc is None}
        if exc is not None:
            fields["reason"] = f"{type(exc).__name__}: {exc}"
        try:
            now = int(self.ctx.client.drive_time_us)
        except Exception:  # the client may be the thing that broke
            now = None
        self.ctx.event("procedure_end", drive_time_us=now, **fields)

    # -- schedule steps ---------------------------------------------------
    @property
    def now_us(self) -> int:
        return int(self.ctx.client.drive_time_us)

    def command(self, amplitude_n: float, frequency_hz: float, phase_deg: float,
                purpose: str) -> AppliedAck:
        """Send a force set-point, wait for its acknowledgement, record both."""
        client = self.ctx.client
        phase_deg = phase_deg % 360.0
        sequence = int(client.command_force(amplitude_n, frequency_hz, phase_deg))
        self.ctx.event(
            "command_sent", drive_time_us=self.now_us, sequence=sequence, command="force",
            amplitude_n=float(amplitude_n), frequency_hz=float(frequency_hz),
            phase_deg=float(phase_deg), purpose=purpose, procedure=self.procedure.name,
        )
        ack = client.wait_ack(sequence, check=False)
        result = int(ack.result)
        applied = int(ack.applied_time_us)
        self.ctx.event(
            "command_ack", drive_time_us=applied, sequence=int(ack.sequence),
            command_kind=int(ack.kind), result=result, applied_time_us=applied, purpose=purpose,
            procedure=self.procedure.name,
        )
        if result != CommandResult.APPLIED:
            name = _result_name(result)
            raise ScheduleAborted(
                f"{self.procedure.name}: expected the drive to apply the {purpose} command "
                f"({amplitude_n:g} N, {frequency_hz:g} Hz, {phase_deg:g} deg), "
                f"but it refused it ({name})"
            )
        return AppliedAck(int(ack.sequence), result, applied)

    def start_level(self, amplitude_n: float, frequency_hz: float, phase_deg: float,
                    spin_up_timeout_s: float) -> AppliedAck:
        """Bring the drive to RUNNING at the start level (enable it if needed)."""
        client = self.ctx.client
        self.step = "start level"
        if self._state() != DriveState.RUNNING:
            ack = self._enable_then_command(amplitude_n, frequency_hz, phase_deg)
            deadline = self.now_us + seconds_to_us(spin_up_timeout_s)
            while self._state() != DriveState.RUNNING:
                if self.now_us >= deadline:
                    raise ScheduleAborted(
                        f"{self.procedure.name}: expected the drive to reach RUNNING within "
                        f"{spin_up_timeout_s:g} s of drive time, but it is "
                        f"{_state_name(self._state())}"
                    )
                client.advance_until(self.now_us + STATE_POLL_US)
            return ack
        return self.command(amplitude_n, frequency_hz, phase_deg, purpose="start level")

    def hold_until(self, drive_time_us: int, step: str) -> None:
        """Let drive time pass until ``drive_time_us`` (reporting progress)."""
        self.step = step
        client = self.ctx.client
        while self.now_us < drive_time_us:
            client.advance_until(min(drive_time_us, self.now_us + HOLD_CHUNK_US))
            self._progress()

    def hold_for(self, seconds: float, step: str) -> None:
        self.hold_until(self.now_us + seconds_to_us(seconds), step)

    # -- internals --------------------------------------------------------
    def _enable_then_command(self, amplitude_n: float, frequency_hz: float,
                             phase_deg: float) -> AppliedAck:
        client = self.ctx.client
        sent = self.now_us
        self.ctx.event("command_sent", drive_time_us=sent, command="control", request="enable",
                       procedure=self.procedure.name, purpose="enable")
        ack = client.enable()
        if ack is not None and hasattr(ack, "applied_time_us"):
            self.ctx.event(
                "command_ack", drive_time_us=int(ack.applied_time_us),
                sequence=int(ack.sequence), command_kind=int(ack.kind), result=int(ack.result),
                applied_time_us=int(ack.applied_time_us), purpose="enable",
                procedure=self.procedure.name,
            )
        return self.command(amplitude_n, frequency_hz, phase_deg, purpose="start level")

    def _state(self) -> int:
        status = self.ctx.client.status
        return int(status.state) if status is not None else -1

    def _progress(self) -> None:
        done = (self.now_us - self.start_us) / self.planned_us
        self.ctx.progress(Progress(self.procedure.name, self.step, self.now_us,
                                   min(1.0, max(0.0, done))))


def _result_name(code: int) -> str:
    try:
        return CommandResult(code).name
    except ValueError:
        return f"result {code}"


def _state_name(code: int) -> str:
    try:
        return DriveState(code).name
    except ValueError:
        return f"state {code}"

