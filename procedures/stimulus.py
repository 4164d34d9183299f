"""Stimulus parameters of the Table 4 procedures: fields, types, units and validation.

These say *what the bench asks the drive to do*. Their VALUES live in one place only:
the ``[procedures.<name>.parameters]`` tables of the spec file (procedures/table4.toml,
where each is documented with its reason), because Table 4 itself defines the stimuli
(the 300 N, 1 Hz and 180 deg steps, the working band). The classes here carry no
defaults; :func:`parameters_from_spec` builds them from a spec's table, and every
value is checked with a :class:`SpecError` naming the key, what was expected and what
was given.

Checks against the spec (:func:`check_against_spec`): every frequency the procedure
commands lies in the spec's working band, and the observation (``observe_s``) covers
every span the spec's measurements of the procedure are scored over (a recording made
with a shorter observation could only score ERROR).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

from procedures.errors import SpecError
from procedures.spec_records import ProcedureSpec

# What a field's value must be, by kind (the message's "expected ...").
_KINDS: dict[str, str] = {
    "frequency": "a frequency > 0",
    "frequencies": "a non-empty list of frequencies > 0",
    "amplitude": "an amplitude >= 0",
    "step": "a non-zero step",
    "angle": "a finite angle",
    "duration": "a duration >= 0",
    "positive_duration": "a duration > 0",
}


def _param(unit: str, kind: str, doc: str) -> Any:
    """A parameter field: no default (the spec gives the value), with unit and kind."""
    assert kind in _KINDS, kind
    return field(metadata={"unit": unit, "kind": kind, "doc": doc})


def _fmt(value: Any) -> str:
    return repr(value)


def _is_number(value: Any) -> bool:
    return (not isinstance(value, bool) and isinstance(value, int | float)
            and math.isfinite(value))


def _check_value(kind: str, value: Any) -> bool:
    if kind == "frequencies":
        return (isinstance(value, tuple | list) and len(value) > 0
                and all(_is_number(v) and v > 0 for v in value))
    if not _is_number(value):
        return False
    if kind in ("frequency", "positive_duration"):
        return bool(value > 0)
    if kind in ("amplitude", "duration"):
        return bool(value >= 0)
    if kind == "step":
        return bool(value != 0)
    return True  # angle: any finite number


@dataclass(frozen=True)
class StimulusParameters:
    """Base of the parameter records: validation on construction, shared helpers."""

    procedure: ClassVar[str]  # the procedure (and spec table) these parameters belong to
    if TYPE_CHECKING:  # fields every subclass declares (not fields of the base)
        settle_s: float
        observe_s: float

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            kind = f.metadata["kind"]
            value = getattr(self, f.name)
            if not _check_value(kind, value):
                raise SpecError(f"{self.key(f.name)}: expected {_KINDS[kind]} "
                                f"({f.metadata['unit']}), but got {_fmt(value)}")
            if kind == "frequencies":
                object.__setattr__(self, f.name, tuple(float(v) for v in value))
            else:
                object.__setattr__(self, f.name, float(value))

    @classmethod
    def key(cls, name: str) -> str:
        return f"spec.{cls.procedure}.parameters.{name}"

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def units(cls) -> dict[str, str]:
        return {f.name: str(f.metadata["unit"]) for f in dataclasses.fields(cls)}

    @property
    def planned_s(self) -> float:
        """Planned drive time of the schedule after spin-up (for progress reports)."""
        return float(self.settle_s) + float(self.observe_s)

    @property
    def observation_s(self) -> float:
        """Length of the scored observation after its anchor (every procedure has one)."""
        return float(self.observe_s)

    def commanded_frequencies_hz(self) -> tuple[float, ...]:
        """Every frequency the schedule commands (checked against the working band)."""
        out: list[float] = []
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.metadata["kind"] == "frequency":
                out.append(float(value))
            elif f.metadata["kind"] == "frequencies":
                out.extend(float(v) for v in value)
        return tuple(out)


@dataclass(frozen=True)
class ZeroForceHoldParameters(StimulusParameters):
    """Hold dtheta = pi (commanded amplitude 0 N) at one frequency, then observe."""

    frequency_hz: float = _param("Hz", "frequency", "frequency held at dtheta = pi")
    settle_s: float = _param("s", "duration", "hold before the observation")
    observe_s: float = _param("s", "positive_duration", "observation (scored)")
    spin_up_timeout_s: float = _param("s", "positive_duration",
                                      "longest wait for RUNNING (else a run error)")


@dataclass(frozen=True)
class MinimumForceParameters(ZeroForceHoldParameters):
    """dtheta = pi at the rated frequency: commanded amplitude 0 N (paper Fig. 11(c))."""

    procedure: ClassVar[str] = "minimum_force"


@dataclass(frozen=True)
class SynchronizationParameters(ZeroForceHoldParameters):
    """The paper's Fig. 11 conditions: reference dtheta = pi at the rated frequency."""

    procedure: ClassVar[str] = "synchronization"


@dataclass(frozen=True)
class AmplitudeStepParameters(StimulusParameters):
    """Amplitude step at the rated frequency (Table 4: 300 N; paper Fig. 12)."""

    procedure: ClassVar[str] = "amplitude_step"
    frequency_hz: float = _param("Hz", "frequency", "frequency of the whole procedure")
    base_amplitude_n: float = _param("N", "amplitude", "amplitude before the step")
    step_n: float = _param("N", "step", "amplitude step (Table 4: 300 N)")
    phase_deg: float = _param("deg", "angle", "commanded phase")
    settle_s: float = _param("s", "duration", "hold at the base level before the step")
    observe_s: float = _param("s", "positive_duration", "observation after the applied step")
    spin_up_timeout_s: float = _param("s", "positive_duration",
                                      "longest wait for RUNNING (else a run error)")


@dataclass(frozen=True)
class FrequencyStepParameters(StimulusParameters):
    """Frequency step from the rated frequency (Table 4: 1 Hz; paper Fig. 13)."""

    procedure: ClassVar[str] = "frequency_step"
    base_frequency_hz: float = _param("Hz", "frequency", "frequency before the step")
    step_hz: float = _param("Hz", "step", "frequency step (Table 4: 1 Hz)")
    amplitude_n: float = _param("N", "amplitude", "commanded amplitude")
    phase_deg: float = _param("deg", "angle", "commanded phase")
    settle_s: float = _param("s", "duration", "hold at the base level before the step")
    observe_s: float = _param("s", "positive_duration", "observation after the applied step")
    spin_up_timeout_s: float = _param("s", "positive_duration",
                                      "longest wait for RUNNING (else a run error)")

    def commanded_frequencies_hz(self) -> tuple[float, ...]:
        return (self.base_frequency_hz, self.base_frequency_hz + self.step_hz)


@dataclass(frozen=True)
class PhaseStepParameters(StimulusParameters):
    """Phase step at the rated frequency (Table 4: 180 deg; paper Fig. 14)."""

    procedure: ClassVar[str] = "phase_step"
    frequency_hz: float = _param("Hz", "frequency", "frequency of the whole procedure")
    amplitude_n: float = _param("N", "amplitude", "commanded amplitude")
    base_phase_deg: float = _param("deg", "angle", "phase before the step")
    step_deg: float = _param("deg", "step", "phase step (Table 4: 180 deg)")
    settle_s: float = _param("s", "duration", "hold at the base level before the step")
    observe_s: float = _param("s", "positive_duration", "observation after the applied step")
    spin_up_timeout_s: float = _param("s", "positive_duration",
                                      "longest wait for RUNNING (else a run error)")


@dataclass(frozen=True)
class FrequencyAccuracyParameters(StimulusParameters):
    """Steady operation at points across the working band (Table 4: 19..23 Hz)."""

    procedure: ClassVar[str] = "frequency_accuracy"
    frequencies_hz: tuple[float, ...] = _param("Hz", "frequencies", "test points, in order")
    amplitude_n: float = _param("N", "amplitude", "commanded amplitude")
    phase_deg: float = _param("deg", "angle", "commanded phase")
    settle_s: float = _param("s", "duration", "hold after each point's applied command")
    observe_s: float = _param("s", "positive_duration", "observation of each point (scored)")
    spin_up_timeout_s: float = _param("s", "positive_duration",
                                      "longest wait for RUNNING (else a run error)")

    @property
    def planned_s(self) -> float:
        return len(self.frequencies_hz) * (self.settle_s + self.observe_s)


def parameters_from_mapping(cls: type[StimulusParameters], values: Mapping[str, Any]
                            ) -> StimulusParameters:
    """``cls`` from a table of values: exactly its fields (unknown/missing keys named)."""
    names = cls.field_names()
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise SpecError(f"spec.{cls.procedure}.parameters: unknown key(s) "
                        f"{', '.join(unknown)}; expected keys: {', '.join(names)}")
    missing = [n for n in names if n not in values]
    if missing:
        raise SpecError(f"spec.{cls.procedure}.parameters: missing required key(s) "
                        f"{', '.join(missing)}")
    return cls(**{n: values[n] for n in names})


def check_against_spec(parameters: StimulusParameters, procedure: ProcedureSpec,
                       band_hz: tuple[float, float]) -> None:
    """SpecError unless the stimulus fits the spec: frequencies in the working band and
    an observation covering every span the procedure's measurements are scored over."""
    low, high = band_hz
    for frequency in parameters.commanded_frequencies_hz():
        if not low <= frequency <= high:
            raise SpecError(f"spec.{procedure.name}.parameters: expected every commanded "
                            f"frequency inside the working band {low:g}..{high:g} Hz, "
                            f"but got {frequency:g} Hz")
    observe = parameters.observation_s
    for m in procedure.measurements:
        spans = [("span_s", m.span_s)]
        if m.final_span_s is not None:
            spans.append(("final_span_s", m.final_span_s))
        for key, (_, end) in spans:
            if end > observe + 1e-9:
                raise SpecError(
                    f"spec.{m.key}.{key}: expected to end within the observation "
                    f"(spec.{procedure.name}.parameters.observe_s = {observe:g} s), "
                    f"but it ends at {end:g} s")


def parameters_from_spec(cls: type[StimulusParameters], procedure: ProcedureSpec,
                         band_hz: tuple[float, float]) -> StimulusParameters:
    """The validated stimulus of ``procedure`` (a spec's table) as ``cls``."""
    parameters = parameters_from_mapping(cls, procedure.parameters)
    check_against_spec(parameters, procedure, band_hz)
    return parameters


__all__ = [
    "AmplitudeStepParameters",
    "FrequencyAccuracyParameters",
    "FrequencyStepParameters",
    "MinimumForceParameters",
    "PhaseStepParameters",
    "StimulusParameters",
    "SynchronizationParameters",
    "check_against_spec",
    "parameters_from_mapping",
    "parameters_from_spec",
]
