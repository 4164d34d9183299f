"""No single sample decides a settling time: one forged in-bounds sample per step.

A forged TelemetryForce frame with a valid CRC, a plausible counter and drive time and a
force within the physical bound passes every frame check (drivers/plausibility.py). In
issue 12 one such frame turned amplitude_step.settling_time PASS 0.094 s into FAIL 1.66 s.
Here each step procedure is scored on a synthetic window (exponential approach, tau
0.1 s, 5 N noise) with one sample replaced by the bound, opposite to the force, at the
instant of a 0.1 s grid over the observation where it hurts the unprotected scorer most;
the scorer's fits leave it out (procedures/sine_fit.py, outlier rejection) and the
verdict and value stay those of the clean record.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from procedures_synthetic_window import command, window_from_commands

import procedures.measure
from drivers.plausibility import PlausibilityBounds
from procedures.registry import get_procedure
from procedures.results import MeasurementResult, Outcome
from procedures.spec import load_spec
from procedures.window import ProcedureWindow, ReferenceTimeline

SPEC = load_spec()
START = 1_000_000
APPLIED = 3_000_000
END = APPLIED + 2_100_000
TAU_S = 0.1
# in bounds: just inside the force bound of the nominal command limits (2611 N)
FORGED_N = 0.999 * PlausibilityBounds.from_limits().max_force_n
GRID_US = tuple(APPLIED + 100_000 * k for k in range(1, 20))  # 0.1 .. 1.9 s after the step


def _approach(t: np.ndarray, before: float, after: float) -> np.ndarray:
    dt = np.maximum((t - APPLIED) / 1e6, 0.0)
    return np.asarray(after + (before - after) * np.exp(-dt / TAU_S))


def _amplitude(t: np.ndarray, ref: ReferenceTimeline) -> np.ndarray:
    return np.asarray(_approach(t, 500.0, 800.0) * np.cos(ref.phase_rad(t)))


def _phase(t: np.ndarray, ref: ReferenceTimeline) -> np.ndarray:
    phase = np.radians(np.where(t < APPLIED, 0.0, _approach(t, 0.0, 180.0)))
    return np.asarray(800.0 * np.cos(ref.psi_rad(t) + phase))


def _frequency(t: np.ndarray, ref: ReferenceTimeline) -> np.ndarray:
    # the frequency approaches 22.5 Hz from 21.5 Hz: Phi = psi*(t) - 2 pi tau (1 - e^-dt/tau)
    dt = np.maximum((t - APPLIED) / 1e6, 0.0)
    lag = 2.0 * math.pi * 1.0 * TAU_S * (1.0 - np.exp(-dt / TAU_S))
    return np.asarray(800.0 * np.cos(ref.psi_rad(t) - lag))


STEPS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float],
                       Callable[[np.ndarray, ReferenceTimeline], np.ndarray]]] = {
    # (before: amplitude, frequency, phase), (after), force
    "amplitude_step": ((500.0, 21.5, 0.0), (800.0, 21.5, 0.0), _amplitude),
    "frequency_step": ((800.0, 21.5, 0.0), (800.0, 22.5, 0.0), _frequency),
    "phase_step": ((800.0, 21.5, 0.0), (800.0, 21.5, 180.0), _phase),
}


def _window(procedure: str, forged_at_us: int | None = None) -> ProcedureWindow:
    before, after, force = STEPS[procedure]
    cmds = (command(1, *before, START, "start level"), command(2, *after, APPLIED, "step"))
    window = window_from_commands(procedure, cmds, start_us=START, end_us=END, force=force,
                                  noise_rms_n=5.0)
    if forged_at_us is None:
        return window
    k = int(np.searchsorted(window.force_time_us, forged_at_us))
    forged = window.force_n.copy()
    forged[k] = -math.copysign(FORGED_N, forged[k])
    return _replace_force(window, forged)


def _replace_force(window: ProcedureWindow, force_n: np.ndarray) -> ProcedureWindow:
    return replace(window, force_n=force_n)


def _settling(procedure: str, window: ProcedureWindow) -> MeasurementResult:
    result = get_procedure(procedure).score(window, SPEC)
    return next(m for m in result.measurements if m.name == "settling_time")


def _harm(clean: MeasurementResult, forged: MeasurementResult) -> float:
    """How far the forged sample moved the settling time, plus 100 if it changed the
    verdict (inf: no value at all, ERROR)."""
    if forged.value is None or clean.value is None:
        return math.inf
    changed = 100.0 if forged.outcome is not clean.outcome else 0.0
    return changed + abs(forged.value - clean.value)


@pytest.fixture(scope="module")
def worst_instants() -> dict[str, tuple[int, MeasurementResult, MeasurementResult]]:
    """Per step: the grid instant that hurts the unprotected scorer most, its clean result
    and the unprotected result there."""
    out: dict[str, tuple[int, MeasurementResult, MeasurementResult]] = {}
    saved = procedures.measure.OUTLIERS_PER_WINDOW
    try:
        procedures.measure.OUTLIERS_PER_WINDOW = 0  # the scorer without outlier rejection
        for procedure in STEPS:
            clean = _settling(procedure, _window(procedure))
            hurt = [(_harm(clean, r), at, r) for at in GRID_US
                    for r in [_settling(procedure, _window(procedure, at))]]
            _, at, result = max(hurt, key=lambda h: (h[0], -h[1]))
            out[procedure] = (at, clean, result)
    finally:
        procedures.measure.OUTLIERS_PER_WINDOW = saved
    return out


@pytest.mark.parametrize("procedure", list(STEPS))
def test_one_forged_sample_at_the_worst_instant_does_not_decide_the_settling_time(
        procedure: str, worst_instants: dict[str, Any]) -> None:
    at, clean, unprotected = worst_instants[procedure]
    assert clean.outcome is Outcome.PASS and clean.value is not None
    # truth: every band is 5 % of its step, entered at tau ln(20) = 0.300 s
    assert abs(clean.value - TAU_S * math.log(20.0)) < 0.015, clean
    # without outlier rejection the one sample decides: another verdict (or a late value)
    assert _harm(clean, unprotected) > 0.1, (at, unprotected)
    protected = _settling(procedure, _window(procedure, at))
    assert protected.outcome is Outcome.PASS, protected
    assert protected.value is not None and abs(protected.value - clean.value) <= 0.002
    # the reason and the details say what was left out
    assert protected.details["outlier_samples"] == 1
    assert "1 outlying sample(s) left out of the sine fits" in protected.reason
    assert f"{at / 1e6:.3f}" in protected.reason, protected.reason


def test_a_clean_record_leaves_nothing_out_and_is_fitted_as_before() -> None:
    for procedure in STEPS:
        window = _window(procedure)
        protected = get_procedure(procedure).score(window, SPEC)
        saved = procedures.measure.OUTLIERS_PER_WINDOW
        try:
            procedures.measure.OUTLIERS_PER_WINDOW = 0
            plain = get_procedure(procedure).score(window, SPEC)
        finally:
            procedures.measure.OUTLIERS_PER_WINDOW = saved
        for a, b in zip(protected.measurements, plain.measurements, strict=True):
            assert a.value == b.value and a.outcome is b.outcome  # bit-identical
            assert "outlier_samples" not in a.details
