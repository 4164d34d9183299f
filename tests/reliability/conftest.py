"""Session fixtures of the reliability tests: small real recordings to damage copies of.

One lockstep ``bench run --procedure amplitude_step`` per verdict, made once per test
session: ``pass`` with the Table 4 spec, ``fail`` with the same spec but a settling
limit of 0.06 s +- 0.01 s (the run settles in about 0.1 s), so damage can be tried in both
directions (PASS -> FAIL and FAIL -> PASS).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from bench.cli import cli

PROJECT_ROOT = Path(__file__).resolve().parents[2]
_BLOCK = (b'limit = { high = %s, unit = "s" }\n'
          b"# 20 ms: grid resolution 5 ms / sqrt(12), noise timing jitter (about 5 ms at 5 N RMS\n"
          b"# noise), residual window lag (< 2 ms after correction), all k = 2, rounded up.\n"
          b"uncertainty = %s\n")
STRICT_LIMIT = b'limit = { high = 0.06, unit = "s" }'
STRICT_SETTLING = (_BLOCK % (b"0.5", b"0.02"), _BLOCK % (b"0.06", b"0.01"))


@pytest.fixture(scope="session")
def base_recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """{"pass": recording, "fail": recording}: amplitude_step runs, scored PASS and FAIL."""
    out: dict[str, Path] = {}
    spec_text = (PROJECT_ROOT / "procedures" / "table4.toml").read_bytes()
    assert spec_text.count(STRICT_SETTLING[0]) == 1  # amplitude_step's settling limit
    strict = tmp_path_factory.mktemp("spec") / "strict.toml"
    strict.write_bytes(spec_text.replace(*STRICT_SETTLING))
    for verdict, spec in (("pass", None), ("fail", strict)):
        folder = tmp_path_factory.mktemp(f"base-{verdict}")
        args = ["run", "--procedure", "amplitude_step", "--report", "json", "--out", str(folder)]
        if spec is not None:
            args += ["--spec", str(spec)]
        result = CliRunner().invoke(cli, args)
        assert result.exit_code == (0 if verdict == "pass" else 1), result.output
        (path,) = folder.glob("*.mcap")
        record = json.loads(next(folder.glob("*.json")).read_text())
        assert record["outcome"] == verdict.upper()
        out[verdict] = path
    return out
