"""The scorers of the Table 4 procedures: recorded window + spec -> ProcedureResult.

A measurement is computed by the estimator its spec entry names
(:mod:`procedures.spec_rules`), over a span given relative to an *anchor*
drive time chosen by the procedure: the acknowledged applied time of the step
(step procedures) or the start of the observation (steady procedures). Before
an estimator runs, the data of its span is checked (telemetry gaps, frames that
failed E2E, a drive fault); a problem makes the measurement ERROR with the reason.
Each measurement is judged with the larger of the estimate's own uncertainty and
the uncertainty the spec declares for the bench.

Estimators (spec key ``estimator``):

* ``sine_fit_settling_time``: sliding sine fits from the anchor; the settling
  time into ``band`` around the final value (mean over ``final_span_s``) or the command;
* ``sine_fit_steady_error``: mean of the metric over ``span_s`` minus the command
  (amplitude, frequency; in % if ``relative``) or minus the reference (phase, deg);
* ``sine_fit_amplitude_max``: largest fitted amplitude over ``span_s``;
* ``peak_abs``: peak |signal - minus - target| over ``span_s`` (synchronisation, peaks).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from procedures.procedure import Procedure
from procedures.results import MeasurementResult, ProcedureResult
from procedures.signal_analysis import (
    Estimate,
    WindowFits,
    max_amplitude,
    peak_abs,
    settling_time,
    sliding_sine_fit,
    steady_state,
)
from procedures.spec_rules import MeasurementRule, has_rule, rule_for
from procedures.window import US_PER_S, FloatArray, ForceCommandRecord, IntArray, ProcedureWindow

STEP_PURPOSE = "step"


def _us(seconds: float) -> int:
    return round(seconds * US_PER_S)


class Judge:
    """Builds the measurement results of one procedure window."""

    def __init__(self, procedure: Procedure, window: ProcedureWindow, spec: Any) -> None:
        self.procedure = procedure
        self.window = window
        self.spec = spec
        self.results: list[MeasurementResult] = []

    def names(self) -> tuple[str, ...]:
        """Declared measurements the spec defines (optional ones it lacks are skipped)."""
        return tuple(m.name for m in self.procedure.measurements
                     if not m.optional or has_rule(self.spec, self.procedure.name, m.name))

    def rule(self, name: str) -> MeasurementRule:
        return rule_for(self.spec, self.procedure.name, name)

    def error(self, name: str, reason: str) -> None:
        self.results.append(MeasurementResult.error(self.procedure.name, name,
                                                    self.rule(name).limit, reason))

    def judge(self, name: str, est: Estimate, extra: dict[str, float] | None = None) -> None:
        rule = self.rule(name)
        if not est.ok or est.value is None:
            self.error(name, est.reason or "no value could be measured")
            return
        u = max(est.uncertainty, rule.uncertainty) if math.isfinite(est.uncertainty) \
            else est.uncertainty
        details = {k: float(v) for k, v in est.details.items()}
        details.update(extra or {})
        details["estimate_uncertainty"] = float(est.uncertainty)
        result = MeasurementResult.judged(self.procedure.name, name, est.value, rule.limit, u,
                                          details)
        if est.reason:  # keep the estimator's note (e.g. "did not settle")
            reason = f"{result.reason}; {est.reason}" if result.reason else est.reason
            result = MeasurementResult(result.procedure, result.name, result.value,
                                       result.unit, result.limit, result.uncertainty,
                                       result.outcome, reason, result.details)
        self.results.append(result)

    def error_all(self, reason: str) -> ProcedureResult:
        for name in self.names():
            self.error(name, reason)
        return self.finish()

    def finish(self, reason: str = "") -> ProcedureResult:
        order = {m.name: i for i, m in enumerate(self.procedure.measurements)}
        ordered = sorted(self.results, key=lambda r: order.get(r.name, len(order)))
        return ProcedureResult(self.procedure.name, tuple(ordered), self.window.start_us,
                               self.window.end_us, reason)


def _fits(window: ProcedureWindow, rule: MeasurementRule, start_us: int, end_us: int
          ) -> WindowFits:
    four = rule.metric == "frequency" if rule.four_parameter is None else rule.four_parameter
    return sliding_sine_fit(
        window.force_time_us, window.force_n, window_s=rule.window_s, hop_s=rule.hop_s,
        start_us=start_us, end_us=end_us, reference=window.reference.phase_rad,
        # the commanded frequency at each window centre (not the reference's mean slope,
        # which a phase step at the window's edge would bend)
        frequency_hz=window.reference.frequency_hz,
        harmonics=rule.harmonics, four_parameter=four, min_fill=rule.min_fill,
        max_gap_us=_us(rule.max_gap_s),
    )


def _signal(window: ProcedureWindow, name: str) -> tuple[IntArray, FloatArray]:
    signal = name.split(".")[-1]
    table = {
        "Force": (window.force_time_us, window.force_n),
        "Position1": (window.position_time_us, window.position1_deg),
        "Position2": (window.position_time_us, window.position2_deg),
        "Speed1": (window.speed_time_us, window.speed1_rpm),
        "Speed2": (window.speed_time_us, window.speed2_rpm),
    }
    if signal not in table:
        raise ValueError(f"expected a signal of {', '.join(table)}, but got {name!r}")
    return table[signal]


def _target(rule: MeasurementRule, command: ForceCommandRecord | None) -> float:
    if rule.metric == "phase" or command is None:
        return 0.0  # phase is measured relative to the reference timeline
    return command.frequency_hz if rule.metric == "frequency" else command.amplitude_n


SPAN_SLACK_US = 1_000  # a span may overrun the observation by one telemetry period


def measure(judge: Judge, name: str, *, anchor_us: int, command: ForceCommandRecord | None,
            default_span_s: tuple[float, float],
            end_limit_us: int | None = None) -> Estimate | None:
    """Compute measurement ``name`` from ``anchor_us``; returns the estimate (None: ERROR).

    The spec's span must fit in the observation, which ends at ``end_limit_us`` (default:
    the end of the window): a shorter observation is an ERROR, not a shorter span.
    """
    window = judge.window
    rule = judge.rule(name)
    span = rule.span_s or default_span_s
    if end_limit_us is None:
        end_limit_us = window.end_us if window.end_us is not None else anchor_us
    start = anchor_us + _us(span[0])
    end = anchor_us + _us(span[1])
    if end > end_limit_us + SPAN_SLACK_US:
        judge.error(name, f"expected an observation covering {span[0]:g}..{span[1]:g} s after "
                          f"the anchor (the spec's span), but the recording covers "
                          f"{max(0, end_limit_us - anchor_us) / US_PER_S:.3f} s")
        return None
    end = min(end, end_limit_us)
    half = _us(rule.window_s) // 2
    data_start = start
    speed = rule.estimator == "peak_abs" and PEAK_SIGNALS.get(name, ("",))[0].startswith("Speed")
    problems = window.problems(data_start, end, speed=speed)
    if problems:
        judge.error(name, "; ".join(problems))
        return None
    est = _estimate(window, rule, name, start, end, half, command)
    judge.judge(name, est)
    return est


def _estimate(window: ProcedureWindow, rule: MeasurementRule, name: str, start: int, end: int,
              half: int, command: ForceCommandRecord | None) -> Estimate:
    metric: Any = rule.metric
    if rule.estimator == "sine_fit_settling_time":
        # Windows start at the applied time: a window holding samples from before the step
        # measures a mix of two set-points (and its fit may not converge on a jump), so the
        # first usable metric is at start + W/2. A response faster than W/2 reads as W/2.
        fits = _fits(window, rule, start, end)
        final = rule.final_span_s
        center = None if rule.band_center == "final_value" else _target(rule, command)
        return settling_time(
            fits, metric, applied_us=start, end_us=end - half,
            band_half_width=rule.band_half_width, band_center=center,
            final_start_us=None if final is None else start + _us(final[0]) - _us(
                rule.span_s[0] if rule.span_s else 0.0))
    if rule.estimator == "sine_fit_steady_error":
        fits = _fits(window, rule, start, end)
        return steady_state(fits, metric, start_us=start, end_us=end,
                            target=_target(rule, command),
                            relative=rule.relative and rule.metric != "phase")
    if rule.estimator == "sine_fit_amplitude_max":
        return max_amplitude(_fits(window, rule, start, end), start_us=start, end_us=end)
    if rule.estimator == "peak_abs":
        return _peak(window, rule, name, start, end)
    return Estimate.failed(f"the spec names estimator {rule.estimator!r}, which the scorer "
                           f"does not know (sine_fit_settling_time, sine_fit_steady_error, "
                           f"sine_fit_amplitude_max, peak_abs)")


PEAK_SIGNALS = {  # measurement -> (signal, minus) when the rule does not say
    "speed_difference": ("Speed1", "Speed2"),
    "position_difference_error": ("Position1", "Position2"),
    "force_peak": ("Force", None),
}


def _peak(window: ProcedureWindow, rule: MeasurementRule, name: str, start: int,
          end: int) -> Estimate:
    first, second = PEAK_SIGNALS.get(name, ("Force", None))
    t, x = _signal(window, first)
    minus = None
    if second is not None:
        t2, x2 = _signal(window, second)
        if t2.shape != t.shape or not np.array_equal(t, t2):
            return Estimate.failed(f"{first} and {second} samples are not aligned")
        minus = x2
    target = rule.target
    if rule.remove_mean:
        inside = (t >= start) & (t < end)
        target = float(np.mean(x[inside])) if np.any(inside) else 0.0
    gap = window.quality.max_speed_gap_us if "Speed" in first else _us(rule.max_gap_s)
    return peak_abs(t, x, start_us=start, end_us=end, minus=minus, target=target,
                    period=rule.period, resolution=rule.resolution, scale=rule.scale,
                    max_gap_us=gap)


def acknowledged(cmd: ForceCommandRecord | None, what: str) -> str:
    """'' if ``cmd`` was applied and acknowledged, else why not."""
    if cmd is None:
        return f"no {what} command was recorded in the procedure window"
    if cmd.result is None or cmd.applied_us is None:
        return f"no acknowledgement of the {what} command (sequence {cmd.sequence}) was recorded"
    if not cmd.applied:
        return f"the drive refused the {what} command (result code {cmd.result})"
    return ""


def last(commands: tuple[ForceCommandRecord, ...]) -> ForceCommandRecord | None:
    return commands[-1] if commands else None


def score_step(procedure: Procedure, window: ProcedureWindow, spec: Any, *,
               observe_us: int) -> ProcedureResult:
    """Every measurement of a step procedure, anchored at the step's applied time."""
    judge = Judge(procedure, window, spec)
    step = last(window.commands_for(STEP_PURPOSE))
    problem = acknowledged(step, "step")
    if problem or step is None or step.applied_us is None:
        return judge.error_all(problem)
    for name in judge.names():
        measure(judge, name, anchor_us=step.applied_us, command=step,
                default_span_s=(0.0, observe_us / US_PER_S))
    return judge.finish()


def score_steady(procedure: Procedure, window: ProcedureWindow, spec: Any, *,
                 observe_us: int) -> ProcedureResult:
    """Every measurement of a steady procedure, anchored at the start of the observation
    (the last ``observe_us`` of the window)."""
    judge = Judge(procedure, window, spec)
    cmd = last(window.commands)
    problem = acknowledged(cmd, "set-point")
    if problem:
        return judge.error_all(problem)
    end = window.end_us if window.end_us is not None else window.start_us
    anchor = max(window.start_us, end - observe_us)
    for name in judge.names():
        measure(judge, name, anchor_us=anchor, command=cmd,
                default_span_s=(0.0, observe_us / US_PER_S))
    return judge.finish()


def score_band_points(procedure: Procedure, window: ProcedureWindow, spec: Any, *,
                      points: tuple[tuple[float, str], ...], settle_us: int,
                      observe_us: int) -> ProcedureResult:
    """Each measurement at every band point (anchored after its settle); the worst counts."""
    judge = Judge(procedure, window, spec)
    for name in judge.names():
        per_point: list[tuple[float, Estimate]] = []
        failures: list[str] = []
        applied = sorted(c.applied_us for c in window.commands if c.applied_us is not None)
        for frequency, purpose in points:
            label = f"{frequency:g} Hz"
            cmd = last(window.commands_for(purpose))
            problem = acknowledged(cmd, f"{label} point")
            if problem or cmd is None or cmd.applied_us is None:
                failures.append(problem)
                continue
            probe = Judge(procedure, window, spec)
            later = [t for t in applied if t > cmd.applied_us]  # the next point's command
            est = measure(probe, name, anchor_us=cmd.applied_us + settle_us, command=cmd,
                          default_span_s=(0.0, observe_us / US_PER_S),
                          end_limit_us=later[0] if later else None)
            if est is None or not est.ok:
                failures.append(f"{label}: {probe.results[0].reason}")
            else:
                per_point.append((frequency, est))
        if failures:
            judge.error(name, "; ".join(failures))
            continue
        worst_f, worst = max(per_point, key=lambda p: abs(p[1].value or 0.0))
        extra = {f"at_{f:g}_hz": float(e.value or 0.0) for f, e in per_point}
        extra["worst_frequency_hz"] = worst_f
        judge.judge(name, Estimate(True, worst.value, worst.uncertainty, worst.reason, {}),
                    extra=extra)
    return judge.finish()


__all__ = [
    "Judge",
    "acknowledged",
    "measure",
    "score_band_points",
    "score_steady",
    "score_step",
]
