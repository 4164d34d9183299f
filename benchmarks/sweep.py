"""Sweep scale: 16 samples on 1 and on 2 Dask workers, and the per-task overhead.

    .venv/bin/python benchmarks/sweep.py [--samples 16] [--procedure NAME ...]

One sweep (a tolerance spread of the backlash of both sides, ``--samples`` Latin
hypercube draws, default procedure ``amplitude_step``) is run three ways, in one run
of this script, each into a fresh temporary folder:

1. plain: every sample's campaign run one after the other in this process with
   :func:`bench.campaign.run_campaign` and the settings a sweep task builds
   (:func:`bench.sweep.task.campaign_settings`), i.e. ``bench run`` of the same
   campaigns, kernels warm;
2. a LocalCluster of 1 worker process; 3. a LocalCluster of 2 worker processes.

For 2 and 3 the cluster is started and its workers warmed before the clock starts, so
the time is the sweep's own (:func:`bench.sweep.execute.run_sweep`: plan, submit, run,
collect); the cluster start-up is printed beside it. Printed: the wall time of each,
the throughput ratio 1 worker / 2 workers (target >= 1.7 on 2 cores) and the per-task
overhead of the 1-worker sweep against plain (target <= 10 %). The machine is shared:
the figures are ratios measured side by side, and the load average is printed too.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from bench.sweep.spec import SweepSpec

TARGET_RATIO = 1.7
TARGET_OVERHEAD = 0.10
SWEEP_TEXT = """[sweep]
name = "benchmark"
samples = {samples}
seed = 7
sampling = "latin-hypercube"

[campaign]
procedures = {procedures}

[knobs."load.backlash1_rad"]
distribution = "uniform"
low = 0.003
high = 0.005
unit = "rad"

[knobs."load.backlash2_rad"]
distribution = "uniform"
low = 0.005
high = 0.007
unit = "rad"
"""


def plain_runs(spec: SweepSpec, out: Path) -> float:
    from bench.campaign import run_campaign
    from bench.sweep.execute import sample_tasks
    from bench.sweep.sampling import plan_samples
    from bench.sweep.task import campaign_settings

    tasks = sample_tasks(spec, out, plan_samples(spec))

    started = time.perf_counter()
    for task in tasks:
        run_campaign(campaign_settings(task))
    return time.perf_counter() - started


def sweep_on(workers: int, spec: SweepSpec, out: Path) -> tuple[float, float, int]:
    """(sweep seconds, cluster start-up seconds, ERROR rows) on ``workers`` processes."""
    from bench.sweep.execute import WARM_PLUGIN_NAME, WarmKernelsPlugin, dask_client, run_sweep

    started = time.perf_counter()
    with dask_client(workers=workers) as (client, _):
        client.register_plugin(WarmKernelsPlugin(), name=WARM_PLUGIN_NAME)
        ready = time.perf_counter()
        result = run_sweep(spec, out, scheduler=str(client.scheduler_info()["address"]))
        done = time.perf_counter()
    return done - ready, ready - started, result.errors


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--procedure", action="append", dest="procedures")
    args = parser.parse_args(argv)
    from bench.sweep.spec import load_sweep_spec
    from bench.sweep.task import warm_kernels

    procedures = args.procedures or ["amplitude_step"]
    with tempfile.TemporaryDirectory(prefix="bench-sweep-benchmark-") as temp:
        base = Path(temp)
        sweep_file = base / "sweep.toml"
        sweep_file.write_text(SWEEP_TEXT.format(
            samples=args.samples, procedures="[" + ", ".join(f'"{p}"' for p in procedures)
            + "]"))
        spec = load_sweep_spec(sweep_file)
        warm_kernels()
        print(f"{args.samples} samples of {', '.join(procedures)}; load average "
              f"{os.getloadavg()[0]:.1f} at the start", flush=True)
        plain = plain_runs(spec, base / "plain")
        print(f"plain run_campaign, one after the other: {plain:7.1f} s "
              f"({plain / args.samples:.2f} s per campaign)", flush=True)
        one, one_start, one_errors = sweep_on(1, spec, base / "one")
        print(f"sweep on 1 worker:                        {one:7.1f} s "
              f"({one / args.samples:.2f} s per sample; cluster start {one_start:.1f} s; "
              f"{one_errors} ERROR)", flush=True)
        two, two_start, two_errors = sweep_on(2, spec, base / "two")
        print(f"sweep on 2 workers:                       {two:7.1f} s "
              f"({two / args.samples:.2f} s per sample; cluster start {two_start:.1f} s; "
              f"{two_errors} ERROR)", flush=True)
    ratio = one / two
    overhead = one / plain - 1.0
    print(f"throughput ratio 2 workers / 1 worker: {ratio:.2f}x (target >= {TARGET_RATIO}x)")
    print(f"per-task overhead, 1-worker sweep vs plain: {100 * overhead:+.1f} % "
          f"({(one - plain) / args.samples:+.3f} s per task; target <= "
          f"{100 * TARGET_OVERHEAD:.0f} %)")
    print(f"load average at the end {os.getloadavg()[0]:.1f} (2 cores shared)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
