"""A recording sink in a child process, so recording work leaves the bench's GIL.

    sink = SinkProcess(path, dbc_text=..., chunk_interval_s=1.0, compression="zstd")
    sink.write_frames(batch); sink.write_event(log_ns, publish_ns, data)
    report = sink.finish()

:class:`SinkProcess` has the calls of :class:`bench.recording.mcap_sink.RecordingSink`
and forwards each of them, in call order, to ``python -m bench.recording.sink_worker``
over the worker's stdin (:mod:`bench.recording.sink_wire`). E2E classification,
decoding, JSON, MCAP records and compression then run on another core: in a lockstep
campaign they were the largest single cost under the bench's GIL. What stays here is
:func:`bench.recording.frame_batch.frame_batch_from_messages` (in the recorder) and
writing bytes to a pipe.

Every call returns at once: a sender thread writes the records to the pipe, so a slow
start of the worker (its imports take a few tenths of a second) never blocks the
caller. The worker runs in a session of its own, so a Ctrl-C at the terminal reaches
only the bench, which ends the recording itself. If the bench's process dies, the
worker sees the end of its input and finishes the file with everything it received
(so a killed bench leaves a complete file, up to the frames not yet handed over).
A worker that fails (disk full, killed) is reported by :attr:`failure` at once and by
:meth:`finish` as a :class:`~bench.errors.RecordingError`.
"""

from __future__ import annotations

import contextlib
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import bench
from bench.errors import RecordingError
from bench.recording import sink_wire as wire
from bench.recording.frame_batch import FrameBatch
from bench.recording.mcap_sink import COMPRESSION, PendingEvent
from drivers.e2e import FrameStats

WORKER_MODULE = "bench.recording.sink_worker"
FINISH_TIMEOUT_S = 120.0  # the worker compresses and indexes the last chunk; generous
_STDERR_TAIL = 2000  # characters of the worker's stderr quoted when it fails


def _project_root() -> str:
    """The directory that holds the ``bench`` package (so the worker imports this code)."""
    return str(Path(bench.__file__).resolve().parent.parent)


class SinkProcess:
    """The sink's calls, carried out by a worker process (see the module docstring)."""

    def __init__(self, path: str | Path, *, dbc_text: str, chunk_interval_s: float = 1.0,
                 compression: str = "zstd", attach_dbc: bool = True) -> None:
        if not chunk_interval_s > 0:
            raise RecordingError(f"expected chunk_interval_s > 0, but got {chunk_interval_s}")
        if compression not in COMPRESSION:
            raise RecordingError(
                f"expected compression one of {sorted(COMPRESSION)}, but got {compression!r}")
        self.path = Path(path)
        try:  # fail here, not in the worker, when the file cannot be written at all
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.open("wb").close()
        except OSError as exc:
            raise RecordingError(f"cannot create recording {self.path}: {exc}") from exc
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (_project_root(), env.get("PYTHONPATH", "")) if p)
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", WORKER_MODULE], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                start_new_session=True)
        except OSError as exc:
            raise RecordingError(f"cannot start the recording worker for {self.path}: {exc}"
                                 ) from exc
        self._outbox: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self._failure: str | None = None
        self._finished = False
        self._report: wire.SinkReport | None = None
        self._early: wire.SinkReport | None = None  # the report of a worker that exited early
        self._lock = threading.Lock()
        self._sender = threading.Thread(target=self._send_all, name=f"sink:{self.path.name}",
                                        daemon=True)
        self._sender.start()
        self._put(wire.json_record(wire.INIT, {
            "path": str(self.path.resolve()), "dbc_text": dbc_text,
            "chunk_interval_s": float(chunk_interval_s), "compression": compression,
            "attach_dbc": bool(attach_dbc)}))

    # -- the sink's calls ----------------------------------------------------------
    @property
    def pid(self) -> int:
        """The worker's process ID."""
        return self._proc.pid

    @property
    def closed(self) -> bool:
        """True once :meth:`finish` or :meth:`close` was called."""
        return self._finished

    def write_frames(self, batch: FrameBatch, events: Sequence[PendingEvent] = ()) -> None:
        if len(batch) or events:
            self._put(wire.frames_record(batch, events))

    def write_event(self, log_ns: int, publish_ns: int, data: bytes) -> None:
        self._put(wire.event_record(log_ns, publish_ns, data))

    def add_metadata(self, name: str, values: Mapping[str, str]) -> None:
        self._put(wire.json_record(wire.METADATA, {"name": name, "values": dict(values)}))

    def attach(self, name: str, data: bytes, media_type: str, *,
               create_time: int | None = None, log_time: int | None = None) -> None:
        now = time.time_ns()
        self._put(wire.attach_record(name, data, media_type,
                                     now if create_time is None else int(create_time),
                                     now if log_time is None else int(log_time)))

    def flush_if_old(self) -> None:
        """Nothing to do here: the worker closes chunks by their age itself."""

    @property
    def failure(self) -> str | None:
        """Why the worker cannot take more (it failed or exited), or None while it can."""
        if self._early is None and not self._finished and self._proc.poll() is not None:
            with self._lock:
                if self._early is None:  # it has exited: its report (and stderr) are complete
                    out = self._proc.stdout.read() if self._proc.stdout else b""
                    err = self._proc.stderr.read() if self._proc.stderr else b""
                    self._early = self._parse_report(out, err)
                    # the worker's own reason first (a broken pipe is only its consequence)
                    self._failure = self._early.error or self._failure or (
                        f"the recording worker exited early (code {self._proc.returncode})")
        return self._failure

    @property
    def frames_written(self) -> int:
        return self._report.frames_written if self._report is not None else 0

    @property
    def stats(self) -> dict[str, FrameStats]:
        """The E2E counts per direction (known once :meth:`finish` has returned)."""
        return dict(self._report.stats) if self._report is not None else {}

    def finish(self) -> wire.SinkReport:
        """Hand over the rest, let the worker finish the file, and return its report."""
        with self._lock:
            if self._report is not None:
                return self._report
            if not self._finished:
                self._finished = True
                self._outbox.put(wire.record(wire.FINISH))
                self._outbox.put(None)
        self._sender.join()
        if self._early is not None:  # exited before FINISH; its output was read then
            with contextlib.suppress(OSError, ValueError):
                if self._proc.stdin is not None:
                    self._proc.stdin.close()
            self._proc.wait()
            self._report = wire.SinkReport(self._early.frames_written, self._early.stats,
                                           self._failure or self._early.error)
            raise RecordingError(self._report.error or "the recording worker exited early")
        try:
            out, err = self._proc.communicate(timeout=FINISH_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            out, err = self._proc.communicate()
            self._report = wire.SinkReport(error=f"the recording worker did not finish within "
                                                 f"{FINISH_TIMEOUT_S:g} s and was killed")
        else:
            self._report = self._parse_report(out, err)
        if self._report.error is not None:  # the recorder adds "recording PATH failed: "
            raise RecordingError(self._report.error)
        return self._report

    def close(self) -> None:
        """Stop the worker after an error: it finishes the file with what it has."""
        if self._report is not None:
            return
        with contextlib.suppress(RecordingError):
            self.finish()

    # -- internals -----------------------------------------------------------------
    def _put(self, data: bytes) -> None:
        if self._finished:
            raise RecordingError(f"recording {self.path} is already finished")
        failure = self.failure
        if failure is not None:
            raise RecordingError(failure)
        self._outbox.put(data)

    def _send_all(self) -> None:
        pipe = self._proc.stdin
        assert pipe is not None
        broken = False
        while True:
            item = self._outbox.get()
            if item is None:
                break
            if broken:
                continue  # the worker is gone: drop the rest, finish() reports why
            try:
                pipe.write(item)
                if self._outbox.empty():
                    pipe.flush()
            except (BrokenPipeError, OSError, ValueError) as exc:
                broken = True
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self._proc.wait(5.0)  # it is exiting: then its report says why
                if self._proc.poll() is None or self.failure is None:
                    self._failure = f"the recording worker stopped taking data ({exc})"
        # the pipe stays open: finish()'s communicate() flushes and closes it

    def _parse_report(self, out: bytes, err: bytes) -> wire.SinkReport:
        lines = out.strip().splitlines()
        tail = err.decode(errors="replace").strip()[-_STDERR_TAIL:]
        if not lines:
            detail = f": {tail}" if tail else ""
            return wire.SinkReport(error=f"the recording worker exited with code "
                                         f"{self._proc.returncode} without a report{detail}")
        try:
            report = wire.SinkReport.from_line(lines[-1])
        except RecordingError as exc:
            return wire.SinkReport(error=f"{exc} (worker stderr: {tail or 'empty'})")
        if report.error is None and self._failure is not None:
            return wire.SinkReport(report.frames_written, report.stats, self._failure)
        return report


__all__ = ["FINISH_TIMEOUT_S", "WORKER_MODULE", "SinkProcess"]
