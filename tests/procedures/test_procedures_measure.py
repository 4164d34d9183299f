"""The scorers on synthetic procedure windows: the spec's own records, signed errors."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from procedures_synthetic_window import (
    command,
    measurement_table,
    spec_with,
    window_from_commands,
)

from procedures.measure import Judge, limit_margin
from procedures.registry import get_procedure
from procedures.results import Limit, Outcome, ProcedureResult
from procedures.spec import load_spec
from procedures.steady_procedures import point_purpose

SPEC = load_spec()
APPLIED = 3_000_000


def _by_name(result: ProcedureResult) -> dict[str, Any]:
    return {m.name: m for m in result.measurements}


def _amplitude_step_window(tau_s: float = 0.1) -> Any:
    """Ideal force with an exponential 500 -> 800 N approach after the applied step."""
    cmds = (command(1, 500.0, 21.5, 0.0, 1_000_000, "start level"),
            command(2, 800.0, 21.5, 0.0, APPLIED, "step"))

    def gain(t: np.ndarray) -> np.ndarray:
        # amplitude(t) / commanded amplitude: 500 + 300 (1 - exp(-dt / tau)) over 800 N
        dt = np.maximum((t - APPLIED) / 1e6, 0.0)
        approach = 500.0 + 300.0 * (1.0 - np.exp(-dt / tau_s))
        return np.where(t < APPLIED, 1.0, approach / 800.0)

    return window_from_commands("amplitude_step", cmds, start_us=1_000_000,
                                end_us=APPLIED + 2_100_000, gain=gain)


def test_the_scorer_judges_with_the_specs_own_records() -> None:
    procedure = get_procedure("amplitude_step")
    judge = Judge(procedure, _amplitude_step_window(), SPEC)
    for name in procedure.measurement_names():
        assert judge.rule(name) is SPEC.measurement("amplitude_step", name)


def test_spec_lag_correction_setting_is_honoured() -> None:
    # a curved (exponential) approach: the window lag correction moves the band entry
    procedure = get_procedure("amplitude_step")
    window = _amplitude_step_window()
    with_lag = _by_name(procedure.score(window, SPEC))["settling_time"]
    off = spec_with(lambda d: measurement_table(d, "amplitude_step", "settling_time").update(
        lag_correction=False))
    without = _by_name(procedure.score(window, off))["settling_time"]
    assert with_lag.outcome is Outcome.PASS and without.outcome is Outcome.PASS
    assert with_lag.details["lag_correction_s"] > 0.001
    assert without.details["lag_correction_s"] == 0.0
    expected = 0.1 * np.log(300.0 / 15.0)  # tau ln(step / band)
    assert abs((with_lag.value or 0.0) - expected) <= 0.010


def test_steady_errors_keep_their_sign() -> None:
    # the force settles 2 % below the command: the amplitude error is -2 %, not 2 %
    cmds = (command(1, 500.0, 21.5, 0.0, 1_000_000, "start level"),
            command(2, 800.0, 21.5, 0.0, APPLIED, "step"))
    window = window_from_commands("amplitude_step", cmds, start_us=1_000_000,
                                  end_us=APPLIED + 2_100_000,
                                  gain=lambda t: np.where(t < APPLIED, 1.0, 0.98))
    error = _by_name(get_procedure("amplitude_step").score(window, SPEC))["amplitude_error"]
    assert error.value == pytest.approx(-2.0, abs=0.1)
    assert error.outcome is Outcome.PASS


def _band_window(gains: dict[float, float], phase_offset_deg: float = 0.0) -> Any:
    """frequency_accuracy schedule with an amplitude gain per point."""
    p = get_procedure("frequency_accuracy").parameters
    point_us = round((p.settle_s + p.observe_s) * 1e6)
    cmds = [command(1, p.amplitude_n, p.frequencies_hz[0], 0.0, 500_000, "start level")]
    starts = []
    for k, f in enumerate(p.frequencies_hz):
        starts.append(1_000_000 + k * point_us)
        cmds.append(command(k + 2, p.amplitude_n, f, 0.0, starts[-1], point_purpose(f)))
    edges = np.array(starts[1:], dtype=np.int64)
    gain_list = np.array([gains.get(f, 1.0) for f in p.frequencies_hz])

    def gain(t: np.ndarray) -> np.ndarray:
        return np.asarray(gain_list[np.searchsorted(edges, t, side="right")])

    return window_from_commands("frequency_accuracy", cmds, start_us=600_000,
                                end_us=starts[-1] + point_us + 10_000, gain=gain,
                                phase_offset_deg=phase_offset_deg)


def test_band_points_report_amplitude_and_phase_errors() -> None:
    result = get_procedure("frequency_accuracy").score(
        _band_window({20.0: 1.02}, phase_offset_deg=-4.0), SPEC)
    by_name = _by_name(result)
    assert set(by_name) == {"frequency_error", "amplitude_error", "phase_error"}
    amplitude, phase = by_name["amplitude_error"], by_name["phase_error"]
    assert amplitude.limit == Limit(-5.0, 5.0, "%") and phase.limit == Limit(-9.0, 9.0, "deg")
    assert amplitude.value == pytest.approx(2.0, abs=0.1)
    assert amplitude.details["worst_frequency_hz"] == 20.0
    assert amplitude.details["at_19_hz"] == pytest.approx(0.0, abs=0.1)
    assert phase.value == pytest.approx(-4.0, abs=0.1)  # signed: 4 deg late
    assert all(phase.details[f"at_{f:g}_hz"] < 0 for f in (19.0, 20.0, 21.5, 22.0, 23.0))
    assert result.outcome is Outcome.PASS


def test_worst_band_point_is_judged_by_its_signed_margin_to_the_limits() -> None:
    # asymmetric limit -5..1 %: +2 % fails while -3 % (larger in magnitude) passes
    spec = spec_with(lambda d: measurement_table(d, "frequency_accuracy",
                                                 "amplitude_error").update(
        limit={"low": -5.0, "high": 1.0, "unit": "%"}, uncertainty=0.5))
    result = get_procedure("frequency_accuracy").score(
        _band_window({19.0: 1.02, 23.0: 0.97}), spec)
    amplitude = _by_name(result)["amplitude_error"]
    assert amplitude.outcome is Outcome.FAIL
    assert amplitude.value == pytest.approx(2.0, abs=0.1)
    assert amplitude.details["worst_frequency_hz"] == 19.0
    assert amplitude.details["at_23_hz"] == pytest.approx(-3.0, abs=0.1)


def test_limit_margin_is_signed_and_two_sided() -> None:
    two_sided = Limit(-5.0, 1.0, "%")
    assert limit_margin(two_sided, 2.0) == pytest.approx(-1.0)
    assert limit_margin(two_sided, -3.0) == pytest.approx(2.0)
    assert limit_margin(Limit(high=100.0), 40.0) == pytest.approx(60.0)
    assert limit_margin(Limit(low=10.0), 4.0) == pytest.approx(-6.0)
