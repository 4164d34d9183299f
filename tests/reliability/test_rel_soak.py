"""The short soak: benchmarks/soak.py's run for a few seconds, with the same checks.

Realtime clock, full telemetry rate (drivers/actuator.dbc cycle times), the drive
held at 800 N for SOAK_S of drive time: every frame the virtual actuator sends is in the
recording, none refused, the recorder's memory stays flat, and the latency figures are
computed (printed, not asserted: they are the machine's, and vary with its load).
The full run (ten minutes, physics model) is ``benchmarks/soak.py``; its figures
are in docs/reliability.md.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType

SOAK_S = 6.0
EXPECTED_FPS = 2 * 1000 + 2 * 100 + 50 + 20  # DBC cycle times: 1, 1, 10, 10, 20, 50 ms


def load_soak() -> ModuleType:
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "soak.py"
    spec = importlib.util.spec_from_file_location("benchmarks_soak", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their module by name
    spec.loader.exec_module(module)
    return module


def test_short_soak_loses_no_frame(tmp_path: Path) -> None:
    soak = load_soak()
    result = soak.run_soak(SOAK_S, tmp_path / "soak.mcap", model="ideal")
    info = "\n".join(result.lines())  # every assertion says what the soak measured
    print("\n" + info)
    assert result.lost == 0, info
    assert result.recorded == result.sent, info
    assert result.e2e_errors == 0 and result.e2e_lost == 0, info
    assert result.stopped == "", info
    # the full telemetry rate in drive time (frames per wall second and the latencies are
    # figures of the machine's load: printed, and measured by benchmarks/soak.py)
    assert result.frames_sent >= 0.95 * EXPECTED_FPS * SOAK_S, info
    assert result.rss_growth_mb < 50.0, info  # flat: a 6 s recording is ~1 MB on disk
    assert result.recorder_worker == "process", info  # as bench run records
    assert result.worker_peak_rss_mb > 0 and result.worker_rss_growth_mb < 50.0, info
    for figure in (result.delivery, result.pacing):
        assert math.isfinite(figure.p99_ms) and 0 <= figure.p50_ms <= figure.max_ms
