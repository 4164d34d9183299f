"""Start-up cost of a validation library for the TOML inputs (issue 11 item 3, issue 14).

For each candidate (msgspec, pydantic, cattrs, and the bench's own drivers.toml_schema),
side by side in one run and interleaved (so machine load hits all alike), what it adds
to what ``bench --help`` already imports (``bench.cli``):
  * ``python -X importtime -c "import bench.cli; import X"``: the cumulative import time
    of X as Python reports it, i.e. of the modules X brings that bench.cli did not
    (median of the runs, ms);
  * the wall time of that command less that of ``python -c "import bench.cli"``
    (median, ms);
and ``bench --help`` itself (wall time, and which candidates it imports: no third-party
validation library may be among them; issue 14 wants it under 0.2 s). drivers.toml_schema
is imported by ``bench --help`` itself (drivers.station uses it): its row is its own
line of that command's ``-X importtime`` (what it added there), and its wall column is
not measured. Candidates that are not installed are reported as such (``pip install
msgspec pydantic cattrs`` to compare them all; none of them is a dependency of the bench).

    .venv/bin/python benchmarks/validation_import.py [--runs 15]
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import time

OWN = "drivers.toml_schema"
CANDIDATES = ("msgspec", "pydantic", "cattrs", OWN)
HELP_PROBE = (
    "import sys\n"
    "from bench.cli import cli\n"
    "try:\n"
    "    cli.main(['--help'], standalone_mode=False)\n"
    "except SystemExit:\n"
    "    pass\n"
    "names = {m.split('.')[0] for m in sys.modules} | set(sys.modules)\n"
    f"print(','.join(c for c in {CANDIDATES!r} if c in names), file=sys.stderr)\n"
)


def _wall(args: list[str]) -> tuple[float, str]:
    start = time.perf_counter()
    done = subprocess.run([sys.executable, *args], capture_output=True, text=True, check=True)
    return time.perf_counter() - start, done.stderr


def _importtime_ms(stderr: str, module: str) -> float:
    """Cumulative import time of ``module`` from ``-X importtime`` output (0 if it was
    already imported)."""
    for line in stderr.splitlines():
        parts = [p.strip() for p in line.split("|")]
        if len(parts) == 3 and parts[2] == module:
            return int(parts[1]) / 1000.0
    return 0.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15)
    args = parser.parse_args()
    present = [c for c in CANDIDATES if importlib.util.find_spec(c.split(".")[0]) is not None]
    missing = [c for c in CANDIDATES if c not in present]
    baseline: list[float] = []
    bare: list[float] = []
    wall: dict[str, list[float]] = {c: [] for c in present}
    cumulative: dict[str, list[float]] = {c: [] for c in present}
    help_wall: list[float] = []
    help_imports = ""
    for _ in range(args.runs):
        bare.append(_wall(["-c", "pass"])[0])
        baseline.append(_wall(["-c", "import bench.cli"])[0])
        for name in present:
            if name == OWN:  # what it adds to bench --help (drivers.station imports it)
                _, stderr = _wall(["-X", "importtime", "-c", HELP_PROBE])
                cumulative[name].append(_importtime_ms(stderr, name))
                continue
            seconds, _ = _wall(["-c", f"import bench.cli; import {name}"])
            wall[name].append(seconds)
            _, stderr = _wall(["-X", "importtime", "-c", f"import bench.cli; import {name}"])
            cumulative[name].append(_importtime_ms(stderr, name))
        seconds, help_imports = _wall(["-c", HELP_PROBE])
        help_wall.append(seconds)
    base = statistics.median(baseline)
    print(f"{args.runs} runs each, interleaved; medians; python start-up "
          f"{1000 * statistics.median(bare):.1f} ms, import bench.cli {1000 * base:.1f} ms")
    print(f"{'candidate':<22}{'-X importtime (ms)':>20}{'wall - bench.cli (ms)':>22}"
          f"{'x ' + OWN:>23}")
    own = statistics.median(cumulative.get(OWN, [float("nan")]))
    for name in present:
        cum = statistics.median(cumulative[name])
        extra = (f"{1000 * (statistics.median(wall[name]) - base):.1f}" if wall[name]
                 else "(in bench.cli)")
        ratio = f"{cum / own:.1f}" if own > 0 else "-"
        print(f"{name:<22}{cum:>20.1f}{extra:>22}{ratio:>23}")
    for name in missing:
        print(f"{name:<22}{'not installed':>20}")
    help_s = statistics.median(help_wall)
    print(f"bench --help: {1000 * help_s:.0f} ms wall (target < 200 ms, limit 300 ms); "
          f"candidates it imports: {help_imports.strip() or 'none'}")


if __name__ == "__main__":
    main()
