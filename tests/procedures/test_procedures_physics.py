"""The Table 4 campaign on the cross-coupled physics model (virtual_hw.simulation).

Nominal: every counted measurement must pass. Defects (slow: one campaign each):
each injected defect must make exactly the measurements it affects fail.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from procedures_campaign_harness import record_campaign

from drivers.protocol import Strategy
from procedures.registry import all_procedures
from procedures.results import Outcome, ScoredRun
from procedures.scoring import score_recording
from procedures.spec import load_spec
from virtual_hw.parameters import load_config
from virtual_hw.simulation import VirtualDrive


def _campaign(tmp_path: Path, *overrides: str) -> ScoredRun:
    drive = VirtualDrive(load_config(overrides=overrides), strategy=Strategy.CROSS_COUPLED)
    path = record_campaign(tmp_path / "physics.mcap", drive, all_procedures(),
                           strategy=Strategy.CROSS_COUPLED)
    return score_recording(path, load_spec())


def _not_passing(run: ScoredRun) -> dict[tuple[str, str], Outcome]:
    return {(m.procedure, m.name): m.outcome for m in run.measurements
            if m.counts and m.outcome is not Outcome.PASS}


@pytest.fixture(scope="module")
def nominal_run(tmp_path_factory: pytest.TempPathFactory) -> ScoredRun:
    return _campaign(tmp_path_factory.mktemp("nominal"))


def test_nominal_cross_coupled_has_no_failure_or_error(nominal_run: ScoredRun) -> None:
    assert nominal_run.reason == ""
    bad = {k: v for k, v in _not_passing(nominal_run).items()
           if v in (Outcome.FAIL, Outcome.ERROR)}
    assert bad == {}


def test_nominal_cross_coupled_passes_every_table4_measurement(nominal_run: ScoredRun) -> None:
    assert _not_passing(nominal_run) == {}
    assert nominal_run.outcome is Outcome.PASS


# defect -> {measurement: outcomes it may take}; every other counted measurement must pass
FAILS = frozenset({Outcome.FAIL})
DRIFTING = frozenset({Outcome.FAIL, Outcome.INCONCLUSIVE})
DEFECTS: dict[str, dict[tuple[str, str], frozenset[Outcome]]] = {
    # +20 deg on phi*: well beyond the 9 deg steady-state phase limit, after the phase
    # step and at every point of the working band
    "defects.phase_offset_deg=20": {("phase_step", "phase_error"): FAILS,
                                    ("frequency_accuracy", "phase_error"): FAILS},
    # f* 0.2 % high: beyond the 0.1 % frequency limit; the phase against the nominal
    # reference then drifts 15 deg/s, so the phase step does not settle and its mean phase
    # error has a wide spread (FAIL or, within that spread, INCONCLUSIVE)
    "defects.frequency_scale_error=0.002": {
        ("frequency_step", "frequency_error"): FAILS,
        ("frequency_accuracy", "frequency_error"): FAILS,
        ("phase_step", "settling_time"): FAILS,
        ("phase_step", "phase_error"): DRIFTING,
        ("frequency_accuracy", "phase_error"): DRIFTING},
    # 300 N/s slew: the 300 N step takes 1 s, twice the 0.5 s settling limit
    "defects.amplitude_slew_n_per_s=300": {("amplitude_step", "settling_time"): FAILS},
}


@pytest.mark.slow
@pytest.mark.parametrize("override", sorted(DEFECTS))
def test_defect_fails_exactly_the_affected_measurements(tmp_path: Path, override: str) -> None:
    run = _campaign(tmp_path, override)
    affected = _not_passing(run)
    expected = DEFECTS[override]
    assert set(affected) == set(expected)
    for key, outcome in affected.items():
        assert outcome in expected[key], key


@pytest.mark.slow
def test_backlash_mismatch_breaks_the_informational_synchronism(tmp_path: Path) -> None:
    run = _campaign(tmp_path, "defects.extra_backlash2_rad=0.05")
    assert _not_passing(run) == {}
    info = {(m.procedure, m.name): m.outcome for m in run.measurements}
    assert info[("synchronization", "speed_difference")] is Outcome.FAIL
    assert info[("synchronization", "position_difference_error")] is Outcome.FAIL
