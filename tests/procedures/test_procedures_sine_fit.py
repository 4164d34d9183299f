"""IEEE 1057 sine fits on synthetic force records with known truth.

Records: 1 kHz drive-time samples (integer us) with 2 % randomly dropped frames,
8 N RMS noise, 3 % 2nd and 2 % 3rd harmonics, 15 N offset, 0.1 N quantisation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from procedures.errors import SignalAnalysisError
from procedures.signal_analysis import (
    frequency_error,
    sine_fit,
    sliding_sine_fit,
    steady_state,
    wrap_phase,
)
from procedures.synthetic_force import SyntheticForce, constant

START = 1_000_000


@pytest.mark.parametrize("freq", [19.0, 21.5, 23.0])
@pytest.mark.parametrize("seed", [1, 2])
def test_steady_record_amplitude_phase_frequency_within_goals(freq: float, seed: int) -> None:
    truth = SyntheticForce(amplitude=constant(700.0), frequency=constant(freq),
                           phase_deg=constant(-40.0), seed=seed, duration_s=2.0)
    t, x = truth.sample()
    assert t.size < 2000  # frames were dropped
    fit = sine_fit(t, x, freq * 0.99, reference_time_us=START, harmonics=(2, 3))
    assert fit.converged
    # phase of the truth at START: 2 pi f t + phi
    expected_phase = wrap_phase(truth.phase_rad(np.array([START]))[0])
    assert abs(fit.amplitude - 700.0) / 700.0 < 0.005
    assert abs(math.degrees(float(wrap_phase(fit.phase_rad - expected_phase)))) < 0.5
    assert abs(fit.frequency_hz - freq) / freq < 1e-4
    assert abs(fit.offset - truth.offset_n) < 1.0
    # the stated uncertainty (k=2) covers the actual error of the amplitude
    assert abs(fit.amplitude - 700.0) <= 2.0 * fit.amplitude_u + 0.05


def test_sine_fit_agrees_with_scipy_least_squares() -> None:
    truth = SyntheticForce(duration_s=1.0, seed=3)
    t, x = truth.sample()
    fit = sine_fit(t, x, 21.3, reference_time_us=START, harmonics=())
    tau = (t - START) / 1e6

    def resid(p: np.ndarray) -> np.ndarray:
        return p[0] * np.cos(2 * math.pi * p[3] * tau + p[1]) + p[2] - x

    ref = least_squares(resid, [fit.amplitude * 0.9, fit.phase_rad + 0.1, 0.0, 21.3])
    assert ref.success
    assert abs(ref.x[0] - fit.amplitude) < 1e-6 * fit.amplitude
    assert abs(ref.x[3] - fit.frequency_hz) < 1e-8 * fit.frequency_hz
    assert abs(float(wrap_phase(ref.x[1] - fit.phase_rad))) < 1e-7


def test_three_parameter_fit_at_known_frequency() -> None:
    truth = SyntheticForce(amplitude=constant(40.0), noise_rms_n=8.0, duration_s=1.0)
    t, x = truth.sample()
    fit = sine_fit(t, x, 21.5, four_parameter=False, harmonics=(2, 3))
    assert fit.converged and fit.iterations == 0
    assert fit.frequency_hz == pytest.approx(21.5)
    assert abs(fit.amplitude - 40.0) < 1.5  # 8 N noise over 980 samples: u ~ 0.36 N


def test_sliding_windows_and_steady_errors() -> None:
    truth = SyntheticForce(amplitude=constant(800.0), phase_deg=constant(0.0), duration_s=3.0)
    t, x = truth.sample()
    end = START + 3_000_000
    fits = sliding_sine_fit(t, x, window_s=0.5, hop_s=0.25, start_us=START, end_us=end,
                            reference=truth.reference_phase_rad, harmonics=(2, 3))
    assert len(fits) == 11 and bool(np.all(fits.ok))
    assert np.all(np.diff(fits.center_us) == 250_000)
    assert np.all(np.abs(np.degrees(fits.phase_rad)) < 0.5)  # relative to the reference
    amp = steady_state(fits, "amplitude", start_us=START, end_us=end, target=800.0,
                       relative=True)
    assert amp.ok and abs(amp.value or 0.0) < 0.5 and 0 < amp.uncertainty < 0.5
    phase = steady_state(fits, "phase", start_us=START, end_us=end, target=0.0)
    assert phase.ok and abs(phase.value or 0.0) < 0.5
    freq = frequency_error(fits, start_us=START, end_us=end, target_hz=21.5)
    assert freq.ok and abs(freq.value or 0.0) < 0.01
    # a 1 % amplitude error of the drive is seen as 1 % (sign and size)
    low = steady_state(fits, "amplitude", start_us=START, end_us=end, target=808.08,
                       relative=True)
    assert low.value == pytest.approx(-1.0, abs=0.2)


def test_phase_wraps_across_plus_minus_180() -> None:
    truth = SyntheticForce(phase_deg=constant(179.0), duration_s=2.0)
    t, x = truth.sample()
    reference = (np.array([0, 10_000_000]), np.array([0.0, 2 * math.pi * 21.5 * 10.0]))
    fits = sliding_sine_fit(t, x, window_s=0.5, hop_s=0.5, reference=reference)
    err = steady_state(fits, "phase", start_us=START, end_us=START + 2_000_000, target=-179.0)
    assert err.ok and err.value == pytest.approx(-2.0, abs=0.5)  # 179 - (-179) wraps to -2


def test_data_problems_are_reported_not_raised() -> None:
    truth = SyntheticForce(duration_s=2.0, drop_fraction=0.0)
    t, x = truth.sample()
    hole = (t > START + 1_000_000) & (t < START + 1_050_000)  # 50 ms of lost telemetry
    x = x.copy()
    x[:20] = np.nan  # non-finite samples are dropped
    fits = sliding_sine_fit(t[~hole], x[~hole], window_s=0.2, hop_s=0.1, frequency_hz=21.5)
    assert not bool(np.all(fits.ok))
    est = steady_state(fits, "amplitude", start_us=START, end_us=START + 2_000_000,
                       target=800.0, relative=True)
    assert not est.ok and est.value is None
    assert "gap" in est.reason and "unusable" in est.reason
    # too few samples: a record of 10 samples
    short = sliding_sine_fit(t[:10], x[30:40], window_s=0.2, hop_s=0.1, frequency_hz=21.5,
                             start_us=START, end_us=START + 400_000)
    assert len(short) > 0 and not bool(np.any(short.ok))
    assert "too few samples" in short.problems()
    # times that go backwards
    back = t.copy()
    back[100] = back[99]
    bad = sliding_sine_fit(back, x, window_s=0.2, hop_s=0.2, frequency_hz=21.5)
    assert not bool(np.any(bad.ok))


def test_bad_arguments_raise_signal_analysis_error() -> None:
    t, x = SyntheticForce(duration_s=0.5).sample()
    with pytest.raises(SignalAnalysisError, match="expected positive window"):
        sliding_sine_fit(t, x, window_s=-1.0, hop_s=0.1, frequency_hz=21.5)
    with pytest.raises(SignalAnalysisError, match="equal length"):
        sliding_sine_fit(t, x[:-1], window_s=0.1, hop_s=0.1, frequency_hz=21.5)
    with pytest.raises(SignalAnalysisError, match="reference phase or an initial frequency"):
        sliding_sine_fit(t, x, window_s=0.1, hop_s=0.1)
