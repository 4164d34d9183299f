"""Sweep files for the sweep tests: a short campaign (one short procedure) and knobs.

Not a test module (no ``test_`` prefix); imported by tests/bench/test_sweep_*.py.
"""

from __future__ import annotations

from pathlib import Path

from procedures.spec import default_spec_path, load_spec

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
