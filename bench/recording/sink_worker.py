"""``python -m bench.recording.sink_worker``: the recording sink in a process of its own.

Started by :class:`bench.recording.sink_process.SinkProcess`; reads the record stream of
:mod:`bench.recording.sink_wire` on stdin and hands each record to a
:class:`bench.recording.mcap_sink.RecordingSink`, which classifies, decodes and writes
the MCAP file exactly as it does inside the bench's process. A reader thread takes the
records off stdin, so the main loop can close a chunk by its wall-clock age while the
input is idle (``POLL_S``, as the in-process writer thread does).

It stops on FINISH or at the end of its input (the bench's process finished or died):
either way the file gets everything that arrived and its summary. Then it prints one
:class:`~bench.recording.sink_wire.SinkReport` line on stdout and exits 0, or 1 when a
write failed (the report carries the error; the file is finished as far as it can be).
SIGINT is ignored: the bench decides when the recording ends (it also starts this
process in a session of its own, so a Ctrl-C at the terminal reaches only the bench).
SIGTERM (``kill PID``, a service manager stopping everything) ends the input early: what
has arrived is written and the file finished, as at the end of the input.
"""

from __future__ import annotations

import contextlib
import queue
import signal
import sys
import threading
from pathlib import Path
from typing import IO

from bench.errors import RecordingError
from bench.recording import sink_wire as wire
from bench.recording.mcap_sink import RecordingSink

POLL_S = 0.05  # as bench.recording.writer.POLL_S: how often an idle chunk's age is looked at

_Item = tuple[int, bytes] | BaseException | None


def _read_all(stream: IO[bytes], out: queue.SimpleQueue[_Item]) -> None:
    try:
        while (item := wire.read_record(stream)) is not None:
            out.put(item)
            if item[0] == wire.FINISH:
                break
    except BaseException as exc:  # a broken stream: report it, do not die silently
        out.put(exc)
    out.put(None)


def open_sink(body: bytes) -> RecordingSink:
    """The sink an INIT record describes."""
    init = wire.parse_json(body, "INIT")
    try:
        return RecordingSink(
            Path(init["path"]), dbc_text=str(init["dbc_text"]),
            chunk_interval_s=float(init["chunk_interval_s"]),
            compression=str(init["compression"]), attach_dbc=bool(init["attach_dbc"]),
            poll_s=POLL_S, claimed=bool(init.get("claimed", False)))
    except KeyError as exc:
        raise RecordingError(f"expected {exc.args[0]!r} in the INIT record, but it is missing"
                             ) from exc


def apply(sink: RecordingSink, kind: int, body: bytes) -> None:
    """One record of the stream, handed to the sink."""
    if kind == wire.FRAMES:
        sink.write_frames(*wire.parse_frames(body))
    elif kind == wire.EVENT:
        sink.write_event(*wire.parse_event(body))
    elif kind == wire.METADATA:
        meta = wire.parse_json(body, "METADATA")
        sink.add_metadata(str(meta["name"]), {str(k): str(v)
                                              for k, v in dict(meta["values"]).items()})
    elif kind == wire.ATTACH:
        head, data = wire.parse_attach(body)
        sink.attach(str(head["name"]), data, str(head["media_type"]),
                    create_time=int(head["create_time"]), log_time=int(head["log_time"]))
    elif kind == wire.INIT:
        raise RecordingError("expected one INIT record at the start, but got a second one")


def serve(stdin: IO[bytes], stdout: IO[bytes],
          stop: threading.Event | None = None) -> int:
    """Run the sink over ``stdin`` until FINISH, its end or ``stop``; report on ``stdout``."""
    stop = stop if stop is not None else threading.Event()
    sink: RecordingSink | None = None
    error: str | None = None
    try:
        first = wire.read_record(stdin)
        if first is None or first[0] != wire.INIT:
            got = "the end of the input" if first is None else wire.KINDS[first[0]]
            raise RecordingError(f"expected an INIT record first, but got {got}")
        sink = open_sink(first[1])
        items: queue.SimpleQueue[_Item] = queue.SimpleQueue()
        threading.Thread(target=_read_all, args=(stdin, items), name="sink-input",
                         daemon=True).start()
        while True:
            try:
                item = items.get(timeout=POLL_S)
            except queue.Empty:
                if stop.is_set():  # SIGTERM: everything that arrived has been written
                    break
                sink.flush_if_old()
                continue
            if item is None:
                break
            if isinstance(item, BaseException):
                raise item
            kind, body = item
            if kind == wire.FINISH:
                break
            apply(sink, kind, body)
            sink.flush_if_old()
    except Exception as exc:  # disk full, a broken stream: reported, the file finished anyway
        error = f"{type(exc).__name__}: {exc}" if not isinstance(exc, RecordingError) \
            else str(exc)
    report = wire.SinkReport(error=error)
    if sink is not None:
        try:
            sink.finish()
        except Exception as exc:
            error = error or str(exc)
        report = wire.SinkReport(sink.frames_written, dict(sink.stats), error)
    with contextlib.suppress(OSError):  # the bench may be gone: the file is finished anyway
        stdout.write(report.to_line())
        stdout.flush()
    return 0 if error is None else 1


def main() -> int:
    stop = threading.Event()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())
    return serve(sys.stdin.buffer, sys.stdout.buffer, stop)


if __name__ == "__main__":
    raise SystemExit(main())
