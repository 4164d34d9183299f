"""Synthetic force records written as TelemetryForce frames through the MCAP recorder,
read back with bench.recording.reader, then analysed (issue 5: tests go through MCAP).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from bench.recording.reader import Recording
from bench.recording.writer import Recorder
from drivers.codec import Codec
from procedures.signal_analysis import (
    frequency_error,
    settling_time,
    sliding_sine_fit,
    steady_state,
)
from procedures.spec import load_spec
from procedures.synthetic_force import Step, SyntheticForce, constant

APPLIED = 3_000_000
SPEC = load_spec()


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


def _through_mcap(truth: SyntheticForce, codec: Codec, path: Path
                  ) -> tuple[np.ndarray, np.ndarray]:
    t, force = truth.sample()
    # counters count every transmitted frame, so dropped frames show as counter jumps
    index = (t - truth.start_us) // truth.sample_period_us
    rows = codec.encode_rows("TelemetryForce", {"DriveTime": t, "Force": force}, index)
    frame_id = codec.frame_id("TelemetryForce")
    with Recorder(path, codec=codec) as recorder:
        for k in range(rows.shape[0]):
            recorder.on_message_received(can.Message(
                timestamp=1000.0 + t[k] / 1e6, arbitration_id=frame_id, is_extended_id=False,
                data=rows[k].tobytes(), is_rx=True))
    with Recording.open(path) as rec:
        arrays = rec.signals("TelemetryForce")
        assert len(arrays) == t.size  # nothing lost or invented on the way
        return arrays.drive_time_us, np.asarray(arrays["Force"], dtype=np.float64)


@pytest.fixture()
def mcap_path(tmp_path: Path) -> Iterator[Path]:
    path = tmp_path / "synthetic.mcap"
    yield path
    path.unlink(missing_ok=True)


CASES = {
    "amplitude_step": lambda: SyntheticForce(amplitude=Step(500.0, 800.0, APPLIED, 0.1),
                                             phase_deg=constant(20.0), noise_rms_n=5.0,
                                             duration_s=5.0),
    "frequency_step": lambda: SyntheticForce(frequency=Step(21.5, 22.5, APPLIED, 0.1),
                                             phase_deg=constant(20.0), noise_rms_n=5.0,
                                             duration_s=5.0),
    "phase_step": lambda: SyntheticForce(phase_deg=Step(20.0, 200.0, APPLIED, 0.1),
                                         noise_rms_n=8.0, duration_s=5.0),
}


@pytest.mark.parametrize("procedure", sorted(CASES))
def test_scoring_through_mcap(procedure: str, codec: Codec, mcap_path: Path) -> None:
    truth = CASES[procedure]()
    t, force = _through_mcap(truth, codec, mcap_path)

    # steady state before the step: amplitude, phase, frequency against the truth
    steady_fits = sliding_sine_fit(t, force, window_s=0.5, hop_s=0.25, start_us=1_000_000,
                                   end_us=APPLIED, reference=truth.reference_phase_rad,
                                   harmonics=(2, 3))
    span = {"start_us": 1_000_000, "end_us": APPLIED}
    amp0 = truth.amplitude.before
    amp = steady_state(steady_fits, "amplitude", target=amp0, relative=True, **span)
    assert amp.ok and abs(amp.value or 0.0) < 0.5  # %
    phase = steady_state(steady_fits, "phase", target=0.0, **span)  # relative to reference
    assert phase.ok and abs(phase.value or 0.0) < 0.5  # deg
    freq = frequency_error(steady_fits, target_hz=truth.frequency.before, **span)
    assert freq.ok and abs(freq.value or 0.0) < 0.01  # %

    # the step: settling time with the spec's settings, within 10 ms of the truth
    m = SPEC.measurement(procedure, "settling_time")
    assert m.band is not None and m.metric and m.window_s and m.hop_s and m.final_span_s
    end = APPLIED + round(m.span_s[1] * 1e6)
    fits = sliding_sine_fit(t, force, window_s=m.window_s, hop_s=m.hop_s,
                            start_us=APPLIED - 500_000, end_us=end + 500_000,
                            reference=truth.reference_phase_rad, harmonics=m.harmonics)
    est = settling_time(fits, m.metric, applied_us=APPLIED, end_us=end,  # type: ignore[arg-type]
                        band_half_width=m.band.half_width,
                        final_start_us=APPLIED + round(m.final_span_s[0] * 1e6))
    step = {"amplitude_step": truth.amplitude, "frequency_step": truth.frequency,
            "phase_step": truth.phase_deg}[procedure]
    expected = (step.settled_at_us(m.band.half_width) - APPLIED) / 1e6
    assert est.ok and est.value is not None
    assert abs(est.value - expected) <= 0.010, (est.value, expected)
    verdict = m.result(est.value, est.uncertainty, details=est.details)
    assert verdict.outcome.value == "PASS"
    assert math.isclose(verdict.uncertainty, max(m.uncertainty, est.uncertainty))
