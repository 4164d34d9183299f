"""The procedure contract: a schedule of drive commands plus a scorer over a recording.

A :class:`Procedure` knows two things and nothing about files:

* :meth:`Procedure.run` drives the actuator through its schedule in *drive
  time*, only through ``ctx.client`` (the drive client's ``advance_until``
  decides whether waiting means reading telemetry or granting lockstep time),
  and tells the recorder what it did through ``ctx.event``;
* :meth:`Procedure.score` judges a :class:`procedures.window.ProcedureWindow`
  (the part of a recording between its procedure_start and procedure_end
  events, decoded) against the spec's limits.

Stimulus parameters (levels, settle and observe durations) are frozen records
(:mod:`procedures.stimulus`) whose values come from the spec file, like the
acceptance limits: a procedure is built from a spec (:mod:`procedures.registry`).
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

from drivers.drive_records import Ack, DriveStatusValues
from procedures.errors import SpecError
from procedures.results import ProcedureResult
from procedures.spec_records import Spec
from procedures.stimulus import StimulusParameters
from procedures.window import ProcedureWindow


@dataclass(frozen=True)
class MeasurementDecl:
    """A measurement a procedure reports; its limit comes from the spec."""

    name: str
    unit: str
    description: str
    optional: bool = False  # scored only if the spec defines it


@dataclass(frozen=True)
class Progress:
    """A progress report while a procedure runs (for the terminal, not the record)."""

    procedure: str
    step: str  # "settle", "step", "observe", ...
    drive_time_us: int
    fraction: float  # 0..1 of this procedure's schedule


@dataclass(frozen=True)
class PlannedCommand:
    """A force command a procedure's schedule will send, known before it runs.

    ``sources`` names the stimulus parameter(s) each value comes from
    (``{"amplitude": "base_amplitude_n + step_n", ...}``), for messages that say which
    spec value to change; a value set by the procedure itself has no entry.
    """

    amplitude_n: float
    frequency_hz: float
    phase_deg: float  # as sent: 0 <= phase < 360
    purpose: str  # "start level", "step", "point 19 Hz", ...
    sources: Mapping[str, str] = dataclasses.field(default_factory=dict)

    @property
    def values(self) -> tuple[float, float, float]:
        """``(amplitude_n, frequency_hz, phase_deg)``."""
        return self.amplitude_n, self.frequency_hz, self.phase_deg


def planned(values: tuple[float, float, float], purpose: str,
            sources: Mapping[str, str] | None = None) -> PlannedCommand:
    """A :class:`PlannedCommand` of ``(amplitude_n, frequency_hz, phase_deg)`` (phase
    taken modulo 360, as the schedule sends it)."""
    amplitude_n, frequency_hz, phase_deg = values
    return PlannedCommand(float(amplitude_n), float(frequency_hz), float(phase_deg) % 360.0,
                          purpose, dict(sources or {}))


class DriveControl(Protocol):
    """What a schedule uses of the drive client (:class:`drivers.client.DriveClient`)."""

    @property
    def drive_time_us(self) -> int: ...

    @property
    def status(self) -> DriveStatusValues | None: ...

    def enable(self) -> Ack: ...

    def command_force(self, amplitude_n: float, frequency_hz: float,
                      phase_deg: float) -> int: ...

    def wait_ack(self, sequence: int, timeout_s: float | None = None, *,
                 check: bool = True) -> Ack: ...

    def advance_until(self, drive_time_us: int, *, allow_fault: bool = False) -> int: ...


class EventSink(Protocol):
    """Where a schedule records what it did (``bench.recording.writer.Recorder.event``)."""

    def __call__(self, kind: str, drive_time_us: int | None = None,
                 **fields: Any) -> None: ...


ProgressSink = Callable[[Progress], None]


def _ignore_progress(_: Progress) -> None:
    return None


@dataclass(frozen=True)
class ProcedureContext:
    """What a procedure may touch while it runs.

    ``client`` is the drive client (:class:`DriveControl`, what a
    :class:`drivers.client.DriveClient` offers); ``event`` is the recorder's ``event``
    method; ``spec`` is the loaded spec (procedures may read it, e.g. for the rated
    frequency, but never write limits into the schedule).
    """

    client: DriveControl
    event: EventSink
    spec: Spec | None = None
    progress: ProgressSink = _ignore_progress


class Procedure(abc.ABC):
    """One Table 4 procedure: schedule (``run``) and scorer (``score``)."""

    name: ClassVar[str]
    description: ClassVar[str]
    measurements: ClassVar[tuple[MeasurementDecl, ...]]
    parameters_type: ClassVar[type[StimulusParameters]]
    # a subclass narrows this to its own record (an instance of ``parameters_type``)
    parameters: StimulusParameters

    def __init__(self, parameters: StimulusParameters) -> None:
        """``parameters``: the stimulus record of this procedure (from a spec: the one
        source of values; :func:`procedures.registry.get_procedure` takes the packaged
        spec's)."""
        if not isinstance(parameters, self.parameters_type):
            raise TypeError(
                f"{self.name}: expected parameters of type {self.parameters_type.__name__}, "
                f"but got {type(parameters).__name__}"
            )
        self.parameters = parameters

    def parameters_dict(self) -> dict[str, Any]:
        """The stimulus parameters as plain data (recorded in procedure_start)."""
        return {str(k): _plain(v) for k, v in dataclasses.asdict(self.parameters).items()}

    @classmethod
    def parameters_from(cls, fields: Mapping[str, Any] | None,
                        spec: Spec) -> StimulusParameters:
        """Rebuild the stimulus parameters from a recorded procedure_start event.

        The recorded values win (they are what was run); unknown keys are ignored and
        missing ones are taken from ``spec``'s stimulus of this procedure (a spec that
        defines it: the scorer falls back to the packaged one), so a recording made by
        an older or newer bench can be scored.
        """
        base = spec.procedure(cls.name).stimulus
        if not isinstance(base, cls.parameters_type):  # a spec built without its stimulus
            raise SpecError(f"spec.{cls.name}.parameters: expected the stimulus of "
                            f"{cls.parameters_type.__name__}, but got {type(base).__name__}")
        if not fields:
            return base
        known = {f.name for f in dataclasses.fields(cls.parameters_type)}
        values: dict[str, Any] = {key: tuple(value) if isinstance(value, list) else value
                                  for key, value in fields.items() if key in known}
        return dataclasses.replace(base, **values)

    def measurement_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.measurements)

    def planned_commands(self) -> tuple[PlannedCommand, ...]:
        """Every force command :meth:`run` will send, in order (from the parameters).

        The campaign checks them against the command limits before it enables the
        drive. The base returns none: a procedure that does not list its commands is
        only checked command by command by the drive client as it sends them.
        """
        return ()

    @abc.abstractmethod
    def run(self, ctx: ProcedureContext) -> None:
        """Drive the actuator through the schedule and record what was done."""

    @abc.abstractmethod
    def score(self, window: ProcedureWindow, spec: Spec) -> ProcedureResult:
        """Judge the recorded window against the spec (pure: no I/O)."""


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value
