"""Running a sweep on Dask distributed: the embedded LocalCluster or a running scheduler.

:func:`run_sweep` plans the samples (:func:`bench.sweep.sampling.plan_samples`),
creates or checks the sweep folder's plan, skips every sample that is done (verified
manifest, :mod:`bench.sweep.folder`), and submits the others, one Dask task per sample
(:func:`bench.sweep.task.run_sample`), to

* a :class:`distributed.LocalCluster` with one single-threaded worker process per core
  (``workers`` to change), listening on 127.0.0.1 only, when no scheduler is given;
* the scheduler at ``scheduler`` (``tcp://HOST:PORT``) otherwise, whose workers must
  see the sweep folder at the same path (a shared file system) and have this package
  installed.

Nothing is lost and nothing is done twice: a worker that dies mid-task has its task
rescheduled on another worker by Dask (``distributed.scheduler.allowed-failures``
times, then the sample is an ERROR row naming the lost workers); a task's own failure
is an ERROR row (:mod:`bench.sweep.task`); a rerun of the same sweep into the same
folder skips what is done. Rows arrive in completion order through ``on_row`` (for a
progress bar); the result lists them in sample order.

This is the one module that imports Dask.
"""

from __future__ import annotations

import contextlib
import logging
import os
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from distributed import Client, LocalCluster, as_completed
from distributed.diagnostics.plugin import WorkerPlugin

from bench.errors import UsageError
from bench.sweep.folder import (
    prepare_folder,
    supersede_manifest,
    verified_manifest,
    worker_label,
    write_failure,
)
from bench.sweep.sampling import Sample, plan_samples
from bench.sweep.spec import SweepSpec
from bench.sweep.task import ERROR, SampleRow, SampleTask, run_sample, warm_kernels

WARM_PLUGIN_NAME = "bench-warm-kernels"
SCHEDULER_CONNECT_TIMEOUT_S = 30  # a backstop for an unreachable address, never a verdict
LOCAL_HOST = "127.0.0.1"
# The workers' statistical profiler samples every thread's stack every 10 ms under the
# GIL the campaign's drive client needs; a sweep has no use for it (dashboard profiles).
LOCAL_WORKER_CONFIG = {"distributed.worker.profile.enabled": False}


class WarmKernelsPlugin(WorkerPlugin):
    """Loads the physics kernels once per worker process, when the worker starts
    (and again in a worker that replaces a dead one), so no task pays for it."""

    name = WARM_PLUGIN_NAME

    def __init__(self) -> None:
        self.seconds: float | None = None

    def setup(self, worker: Any) -> None:
        self.seconds = warm_kernels()


@dataclass(frozen=True)
class SweepResult:
    """Every sample's row, in sample order, and where the cluster was."""

    rows: tuple[SampleRow, ...]
    out_dir: Path
    cluster: str

    @property
    def ran(self) -> int:
        return sum(1 for r in self.rows if not r.skipped)

    @property
    def skipped(self) -> int:
        return sum(1 for r in self.rows if r.skipped)

    @property
    def errors(self) -> int:
        return sum(1 for r in self.rows if r.outcome == ERROR)


def default_worker_count() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None
                ) -> Iterator[tuple[Client, str]]:
    """A client of the scheduler at ``scheduler``, else of a fresh LocalCluster
    (``workers`` processes, default one per core); closed (and the cluster stopped) on
    exit. Yields the client and a description of the cluster."""
    if scheduler is not None:
        if workers is not None:
            raise UsageError("--workers: expected no worker count with --scheduler (the "
                             f"scheduler's workers run the sweep), but got {workers}")
        try:
            client = Client(scheduler, timeout=SCHEDULER_CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise UsageError(f"--scheduler: expected a running Dask scheduler at "
                             f"{scheduler}, but got: {exc}") from None
        try:
            yield client, f"Dask scheduler {scheduler}"
        finally:
            client.close()
        return
    count = default_worker_count() if workers is None else workers
    if count < 1:
        raise UsageError(f"--workers: expected a count >= 1, but got {count}")
    import dask

    with dask.config.set(LOCAL_WORKER_CONFIG):  # the nannies hand it to their workers
        cluster = LocalCluster(n_workers=count, threads_per_worker=1, processes=True,
                               host=LOCAL_HOST, dashboard_address=f"{LOCAL_HOST}:0",
                               silence_logs=logging.ERROR)
    try:
        client = Client(cluster)
        try:
            yield client, f"LocalCluster of {count} worker process(es)"
        finally:
            client.close()
    finally:
        cluster.close()


def sample_tasks(spec: SweepSpec, out_dir: Path, samples: tuple[Sample, ...]
                 ) -> tuple[SampleTask, ...]:
    c = spec.campaign
    return tuple(SampleTask(sample=s, out_dir=str(Path(out_dir).resolve()),
                            procedures=c.procedures,
                            spec_path=str(c.spec_path.resolve()) if c.spec_path else None,
                            params_path=str(c.params_path.resolve()) if c.params_path
                            else None, sweep_name=spec.name)
                 for s in samples)


def run_sweep(spec: SweepSpec, out_dir: Path, *, scheduler: str | None = None,
              workers: int | None = None,
              on_row: Callable[[SampleRow], None] | None = None,
              on_start: Callable[[int, int, str], None] | None = None,
              retry_errors: bool = False) -> SweepResult:
    """Run every sample of ``spec`` not done yet in ``out_dir`` (see the module docstring).

    ``on_start(total, to_run, cluster)`` is called once the plan is known, ``on_row``
    for every sample's row (skipped ones first). With ``retry_errors`` a sample whose
    recorded run is ERROR (e.g. a host too loaded for the drive client's timeouts) runs
    again; its manifest is set aside (:func:`bench.sweep.folder.supersede_manifest`).
    """
    out = Path(out_dir)
    samples = plan_samples(spec)
    prepare_folder(out, spec, samples)
    rows: dict[int, SampleRow] = {}
    todo: list[Sample] = []
    for sample in samples:
        done = verified_manifest(out, sample)
        if done is not None and retry_errors and done.outcome == ERROR:
            supersede_manifest(out, sample)
            done = None
        if done is None:
            todo.append(sample)
        else:
            rows[sample.index] = SampleRow(sample=sample, outcome=done.outcome,
                                           reason=done.reason, skipped=True,
                                           elapsed_s=done.elapsed_s, worker=done.worker)
    cluster = "no cluster: every sample done"
    if not todo:
        if on_start is not None:
            on_start(len(samples), 0, cluster)
        for row in rows.values():
            _notify(on_row, row)
        return SweepResult(rows=tuple(rows[s.index] for s in samples), out_dir=out,
                           cluster=cluster)
    with dask_client(scheduler, workers) as (client, cluster):
        if on_start is not None:
            on_start(len(samples), len(todo), cluster)
        for row in rows.values():
            _notify(on_row, row)
        client.register_plugin(WarmKernelsPlugin(), name=WARM_PLUGIN_NAME)
        batch = uuid.uuid4().hex[:8]
        futures = {client.submit(run_sample, task, key=f"bench-sample-{task.sample.name}-"
                                 f"{batch}", pure=False): task.sample
                   for task in sample_tasks(spec, out, tuple(todo))}
        try:
            for future in as_completed(futures):
                sample = futures[future]
                row = _row_of(future, sample, out)
                rows[sample.index] = row
                _notify(on_row, row)
        finally:
            client.cancel(list(futures))  # on Ctrl-C: no task is left running
    return SweepResult(rows=tuple(rows[s.index] for s in samples), out_dir=out,
                       cluster=cluster)


def _row_of(future: Any, sample: Sample, out: Path) -> SampleRow:
    """The task's row; a task Dask gave up on (its workers died) becomes an ERROR row."""
    try:
        row: SampleRow = future.result()
        return row
    except Exception as exc:
        reason = f"{type(exc).__name__}: {exc}"
        write_failure(out, sample, reason, f"coordinator {worker_label()}")
        return SampleRow(sample=sample, outcome=ERROR, reason=reason)


def _notify(on_row: Callable[[SampleRow], None] | None, row: SampleRow) -> None:
    if on_row is not None:
        on_row(row)
