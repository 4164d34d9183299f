"""The Table 4 campaign on the cross-coupled physics model (virtual_hw.simulation).

Nominal: every counted measurement must pass. Defects (slow: one campaign each):
each injected defect must make exactly the measurements it affects fail. The same
defects, each on only the procedures it affects, run in default CI
(test_procedures_defect_matrix.py).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from procedures_campaign_harness import record_campaign
from procedures_defects import DEFECTS

from bench.scored_recording import score_file
from drivers.protocol import Strategy
from procedures.registry import all_procedures
from procedures.results import Outcome, ScoredRun
from procedures.spec import load_spec
from virtual_hw.parameters import load_config
from virtual_hw.simulation import VirtualDrive


def _campaign(tmp_path: Path, *overrides: str) -> ScoredRun:
    drive = VirtualDrive(load_config(overrides=overrides), strategy=Strategy.CROSS_COUPLED)
    path = record_campaign(tmp_path / "physics.mcap", drive, all_procedures(),
                           strategy=Strategy.CROSS_COUPLED)
    return score_file(path, load_spec())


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
