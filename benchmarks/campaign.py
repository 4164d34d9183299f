"""Lockstep versus realtime: the same campaign on the same virtual actuator, in one run.

    .venv/bin/python benchmarks/campaign.py [--procedure NAME ...] [--strategy S]

Runs :func:`bench.campaign.run_campaign` on the embedded virtual actuator (nominal
parameters, physics model) twice with the same procedures: once with the lockstep
clock, once with the realtime clock, each writing its recording and a JSON run
record into a temporary directory. Prints, per clock, the wall time of the whole
run (drive + record + score + JSON report) and of the drive phase alone (first to
last message of the recording, host time), the drive time covered, and the speed-up
lockstep / realtime, as drive seconds per wall second of the drive phase (so a run that
stopped early, e.g. on a watchdog fault of an overloaded machine, still compares per
second; the benchmark then says so). The drive phase is what the clock changes; scoring costs the
same in both. Target (issue 6): lockstep at least 20 times faster than realtime.

A short lockstep warm-up run first compiles the numba kernels so their one-time cost
is not charged to the lockstep measurement. Default procedures: the full campaign.
The verdicts of both runs are printed too (they should agree).

The machine is shared and its speed varies from minute to minute, so the lockstep
campaign is run ``--repeat`` times (default 5), interleaved with the realtime run
(half of the lockstep runs before it, half after), and the speed-up is quoted for
the median lockstep run, with the slowest and fastest beside it. The realtime
campaign is paced by the wall clock, so one run of it is enough.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from bench.campaign import CampaignSettings, run_campaign
from bench.recording.reader import Recording
from bench.recording.writer import RECORDER_WORKERS
from drivers.protocol import Strategy

TARGET_SPEED_UP = 20.0


@dataclass(frozen=True)
class Timing:
    clock: str
    wall_s: float
    drive_phase_s: float
    drive_time_s: float
    outcome: str
    problems: tuple[str, ...] = ()

    @property
    def pace(self) -> float:
        """Drive seconds per wall second of the drive phase (1 for realtime)."""
        return self.drive_time_s / self.drive_phase_s if self.drive_phase_s else 0.0


def timed_campaign(clock: str, procedures: tuple[str, ...], strategy: Strategy,
                   out: Path, recorder_worker: str = "process") -> Timing:
    settings = CampaignSettings(procedures=procedures, strategy=strategy, clock=clock,
                                out_dir=out, report_formats=("json",),
                                command_line="benchmarks/campaign.py",
                                recorder_worker=recorder_worker)
    started = time.perf_counter()
    result = run_campaign(settings)
    wall = time.perf_counter() - started
    (run,) = result.runs
    with Recording.open(run.recording_path) as rec:
        span_s = ((rec.end_ns or 0) - (rec.start_ns or 0)) / 1e9
    record = run.record
    drive_s = ((record.end_drive_us or 0) - (record.start_drive_us or 0)) / 1e6
    problems = tuple(f"{p}.{m.name}: {m.outcome.value} {m.reason}" for p, m in record.measurements
                     if m.outcome.value not in ("PASS",) and not m.informational)
    if run.error:
        problems = (f"run stopped early: {run.error}", *problems)
    return Timing(clock, wall, span_s, drive_s, record.outcome.value, problems)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--procedure", action="append", default=[],
                        help="procedure to run (repeatable; default: the full campaign)")
    parser.add_argument("--strategy", default="cross-coupled",
                        choices=[s.label for s in Strategy])
    parser.add_argument("--lockstep-only", action="store_true",
                        help="run only the lockstep campaign (for profiling the lockstep path)")
    parser.add_argument("--recorder-worker", default="process", choices=RECORDER_WORKERS,
                        help="where the recorder decodes and writes (default: process, "
                             "as bench run does)")
    parser.add_argument("--repeat", type=int, default=5,
                        help="lockstep runs; the median one is quoted (default 5)")
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error(f"--repeat: expected at least 1, but got {args.repeat}")
    procedures = tuple(args.procedure)
    strategy = Strategy.from_label(args.strategy)
    worker = args.recorder_worker
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        root = Path(tmp)
        timed_campaign("lockstep", ("minimum_force",), strategy, root / "warmup", worker)
        before = (args.repeat + 1) // 2

        def lockstep_runs(ks: range) -> list[Timing]:
            return [timed_campaign("lockstep", procedures, strategy, root / f"lockstep{k}",
                                   worker) for k in ks]

        locks = lockstep_runs(range(before))
        if args.lockstep_only:
            locks += lockstep_runs(range(before, args.repeat))
            for k, lock in enumerate(locks):
                print(f"lockstep {k + 1}: wall {lock.wall_s:.2f} s, drive phase "
                      f"{lock.drive_phase_s:.2f} s, drive time {lock.drive_time_s:.2f} s "
                      f"({lock.drive_time_s / lock.drive_phase_s:.1f}x faster than realtime), "
                      f"{lock.outcome}")
            lock = median_run(locks)
            print(f"median: drive phase {lock.drive_phase_s:.2f} s "
                  f"({lock.drive_time_s / lock.drive_phase_s:.1f}x faster than realtime)")
            return
        real = timed_campaign("realtime", procedures, strategy, root / "realtime", worker)
        locks += lockstep_runs(range(before, args.repeat))
    lock = median_run(locks)
    print(f"campaign: {', '.join(procedures) or 'full Table 4 campaign'} "
          f"({strategy.label}, embedded virtual actuator, recorder worker: {worker})")
    print(f"{'clock':<9} {'wall s':>8} {'drive phase s':>14} {'drive time s':>13}  "
          f"{'x realtime':>10}  verdict")
    for t in (*locks, real):
        print(f"{t.clock:<9} {t.wall_s:8.2f} {t.drive_phase_s:14.2f} {t.drive_time_s:13.2f}  "
              f"{t.pace:10.2f}  {t.outcome}")
    # drive seconds per wall second, so a run that stopped early still compares fairly
    ratio = lock.pace / real.pace if real.pace else float("inf")
    slowest = min(t.pace for t in locks) / real.pace if real.pace else float("inf")
    fastest = max(t.pace for t in locks) / real.pace if real.pace else float("inf")
    wall_ratio = real.wall_s / lock.wall_s if lock.wall_s else float("inf")
    verdict = "met" if ratio >= TARGET_SPEED_UP else "NOT met"
    print(f"speed-up lockstep vs realtime (median of {len(locks)} lockstep runs): drive phase "
          f"{ratio:.1f}x (slowest run {slowest:.1f}x, fastest {fastest:.1f}x), whole run "
          f"(incl. scoring) {wall_ratio:.1f}x (target >= {TARGET_SPEED_UP:g}x: {verdict})")
    for t in (lock, real):
        for problem in t.problems:
            print(f"  {t.clock}: {problem}")
    if real.drive_time_s < 0.99 * lock.drive_time_s:
        print(f"WARNING: the realtime run covered {real.drive_time_s:.2f} s of drive time of "
              f"{lock.drive_time_s:.2f} s (it stopped early); the speed-up is per drive second "
              f"and the whole-run ratio is not comparable")
    outcomes = {t.outcome for t in (*locks, real)}
    if len(outcomes) > 1:
        print(f"WARNING: verdicts differ between runs: {sorted(outcomes)}")


def median_run(runs: list[Timing]) -> Timing:
    """The run with the median pace (the lower middle one for an even count)."""
    ordered = sorted(runs, key=lambda t: t.pace)
    median = statistics.median_low([t.pace for t in ordered])
    return next(t for t in ordered if t.pace == median)


if __name__ == "__main__":
    main()
