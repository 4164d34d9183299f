"""Sweep files for the sweep tests: a short campaign (one short procedure) and knobs.

Not a test module (no ``test_`` prefix); imported by tests/bench/test_sweep_*.py.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from bench.run_record import MeasurementRecord, ProcedureRecord, RunRecord
from bench.sweep.folder import Manifest, sample_dir, write_manifest
from bench.sweep.sampling import Sample
from procedures.results import Outcome
from procedures.spec import default_spec_path, load_spec

LIMIT_N = 100.0

SHORT_PROCEDURE = "minimum_force"


def write_short_spec(directory: Path) -> Path:
    """Table 4 with minimum_force shortened to 0.5 s settle + 1 s observation (a campaign
    of a few seconds); the spec loader checks the result like any spec file."""
    text = default_spec_path().read_text(encoding="utf-8")
    start = text.index("[procedures.minimum_force.parameters]")
    end = text.index("[procedures.amplitude_step]")
    section = text[start:end]
    for old, new in (("settle_s = 2.0", "settle_s = 0.5"),
                     ("observe_s = 3.0", "observe_s = 1.0"),
                     ("span_s = [0.0, 3.0]", "span_s = [0.0, 1.0]")):
        assert old in section, old
        section = section.replace(old, new)
    path = directory / "short_spec.toml"
    path.write_text(text[:start] + section + text[end:], encoding="utf-8")
    load_spec(path)  # a valid spec, or the test fails here
    return path


def write_sweep(directory: Path, knobs: str, *, samples: int = 2, seed: int = 1,
                sampling: str = "latin-hypercube", name: str = "t") -> Path:
    """A sweep file running the short campaign over ``knobs`` (TOML [knobs.*] tables)."""
    write_short_spec(directory)
    path = directory / "sweep.toml"
    path.write_text(
        f'[sweep]\nname = "{name}"\nsamples = {samples}\nseed = {seed}\n'
        f'sampling = "{sampling}"\n\n'
        f'[campaign]\nprocedures = ["{SHORT_PROCEDURE}"]\nspec = "short_spec.toml"\n\n'
        + knobs, encoding="utf-8")
    return path


BACKLASH_KNOB = """
[knobs."load.backlash1_rad"]
distribution = "uniform"
low = 0.003
high = 0.005
unit = "rad"
"""


def fake_run(out: Path, sample: Sample, value: float, *, corrupt: bool = False) -> None:
    """A sample done: a recording file, its run record and the manifest naming both."""
    folder = sample_dir(out, sample)
    folder.mkdir(parents=True)
    recording = folder / "run_r0.mcap"
    recording.write_bytes(f"recording of {sample.name}".encode())
    sha = hashlib.sha256(recording.read_bytes()).hexdigest()
    outcome = Outcome.PASS if value <= LIMIT_N else Outcome.FAIL
    measurement = MeasurementRecord(name="force_amplitude", value=value, unit="N",
                                    limit_low=None, limit_high=LIMIT_N, uncertainty=5.0,
                                    outcome=outcome)
    record = RunRecord(outcome=outcome, spec_hash="x", recording_path=str(recording),
                       recording_sha256=sha, procedures=(ProcedureRecord(
                           name="minimum_force", outcome=outcome,
                           measurements=(measurement,)),))
    record.save(folder / "run_r0.json")
    if corrupt:
        recording.write_bytes(b"changed after the run")
    write_manifest(out, Manifest(sample=sample, outcome=outcome.value, reason="",
                                 run_record="run_r0.json", recording="run_r0.mcap",
                                 recording_sha256=sha, elapsed_s=1.0, worker="w"))
