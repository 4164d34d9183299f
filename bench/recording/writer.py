"""The recorder: a python-can listener that writes one MCAP file per run.

Thread model: :meth:`Recorder.on_message_received` (called from the
DriveClient's notifier thread and from the sending thread) and
:meth:`Recorder.event` only append to a pending list under a lock; one writer
thread classifies (E2E), decodes and writes them in order, in batches. It
wakes every :data:`POLL_S` so an idle bus still gets its chunk closed.

Chunks are closed (and the file flushed) when the log time of a message is
``chunk_interval_s`` past the chunk's first message, and by the wall clock
when the open chunk is older than ``chunk_interval_s - POLL_S``; together
with the poll delay a crash loses at most about ``chunk_interval_s``.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import can
import numpy as np
import numpy.typing as npt
from mcap.writer import CompressionType, Writer

from bench import __version__
from bench.errors import RecordingError
from bench.recording import schemas
from bench.recording.events import RESERVED_FIELDS
from bench.recording.frame_check import CHECKS, USABLE_CODES, FrameClassifier, stats_metadata
from bench.recording.frame_decoder import TIME_FULL, TIME_NONE, MessageDecoder, build_decoders
from bench.recording.mcap_fast import FastWriter
from bench.recording.schemas import DRIVE_TIME_LOW_SIGNAL, DRIVE_TIME_SIGNAL
from drivers.codec import Codec, dbc_path
from drivers.drive_time import extend_u32, place_low_bits_scalar
from drivers.e2e import FrameCheck, FrameStats

POLL_S = 0.05  # writer-thread period: bounds the delay between a frame and its write
BATCH_WAKE = 2048  # pending frames that wake the writer thread early
MAX_CHUNK_BYTES = 16 * 1024 * 1024  # size bound; chunks normally close by time first
_COMPRESSION = {"zstd": CompressionType.ZSTD, "none": CompressionType.NONE}
_USABLE = (FrameCheck.OK, FrameCheck.LOST_BEFORE)


_Record = tuple[int, int, bytes, int, int]  # channel, log time, data, publish time, sequence


class _PendingEvent:
    __slots__ = ("data", "log_ns", "publish_ns")

    def __init__(self, log_ns: int, publish_ns: int, data: bytes) -> None:
        self.log_ns = log_ns
        self.publish_ns = publish_ns
        self.data = data


class Recorder(can.Listener):
    """Writes raw frames, decoded signals, events, metadata and attachments to MCAP.

    Use as a context manager or call :meth:`finish` (idempotent; :meth:`stop`
    is the same, for python-can's Listener API).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        codec: Codec | None = None,
        chunk_interval_s: float = 1.0,
        compression: str = "zstd",
        dbc_text: str | None = None,
        attach_dbc: bool = True,
    ) -> None:
        if not chunk_interval_s > 0:
            raise RecordingError(f"expected chunk_interval_s > 0, but got {chunk_interval_s}")
        if compression not in _COMPRESSION:
            raise RecordingError(
                f"expected compression one of {sorted(_COMPRESSION)}, but got {compression!r}")
        self.path = Path(path)
        self.codec = codec if codec is not None else Codec()
        if dbc_text is None:
            dbc_text = (dbc_path().read_text() if codec is None
                        else self.codec.database.as_dbc_string())
        self.chunk_interval_s = float(chunk_interval_s)
        self._interval_ns = int(self.chunk_interval_s * 1e9)
        self._classifier = FrameClassifier(self.codec)
        self._decoders = build_decoders(self.codec)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 (closed in finish)
        except OSError as exc:
            raise RecordingError(f"cannot create recording {self.path}: {exc}") from exc
        try:
            self._writer: Writer = FastWriter(self._file, chunk_size=MAX_CHUNK_BYTES,
                                              compression=_COMPRESSION[compression])
        except RuntimeError:  # another mcap release: the stock writer, slower but the same bytes
            self._writer = Writer(self._file, chunk_size=MAX_CHUNK_BYTES,
                                  compression=_COMPRESSION[compression])
        self._writer.start(profile=schemas.PROFILE, library=f"actuator-bench {__version__}")
        self._register_channels()
        self._pending: list[Any] = []
        self._lock = threading.Lock()  # guards _pending and _closed
        self._io_lock = threading.Lock()  # guards the mcap writer
        self._wake = threading.Event()
        self._closed = False
        self._finished = False
        self._stopping = False
        self._error: BaseException | None = None
        self._sequence = 0
        self._drive_ref_us: int | None = None
        self._chunk_first_log: int | None = None
        self._chunk_opened = 0.0
        self.frames_written = 0
        self.add_metadata(schemas.METADATA_RECORDER, {
            "bench_version": __version__,
            "raw_encoding": schemas.RAW_ENCODING,
            "chunk_interval_s": repr(self.chunk_interval_s),
            "compression": compression,
            "started_unix_ns": str(time.time_ns()),
        })
        if attach_dbc:
            self.attach(schemas.DBC_ATTACHMENT, dbc_text.encode(), schemas.DBC_MEDIA_TYPE)
        self._thread = threading.Thread(target=self._run, name=f"recorder:{self.path.name}",
                                        daemon=True)
        self._thread.start()

    # -- public API ----------------------------------------------------------
    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            if self._closed:
                return
            self._pending.append(msg)
            wake = len(self._pending) >= BATCH_WAKE
        if wake:
            self._wake.set()

    def __call__(self, msg: can.Message) -> None:
        self.on_message_received(msg)

    def event(self, kind: str, drive_time_us: int | None = None, **fields: Any) -> None:
        """Record a bench event (see :mod:`bench.recording.events` for the kinds)."""
        if not isinstance(kind, str) or not kind:
            raise RecordingError(f"expected an event kind (non-empty str), but got {kind!r}")
        bad = RESERVED_FIELDS & fields.keys()
        if bad:
            raise RecordingError(f"event fields may not be named {sorted(bad)}")
        record = {"kind": kind, "drive_time_us": None if drive_time_us is None
                  else int(drive_time_us), **fields}
        data = json.dumps(record, separators=(",", ":"), default=str).encode()
        log_ns = time.time_ns()
        publish_ns = log_ns if drive_time_us is None else int(drive_time_us) * 1000
        with self._lock:
            if self._closed:
                raise RecordingError(f"recording {self.path} is already finished")
            self._pending.append(_PendingEvent(log_ns, publish_ns, data))

    def add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """Add an MCAP metadata record (values are stored as strings)."""
        record = {str(k): str(v) for k, v in values.items()}
        self._locked_io(lambda: self._writer.add_metadata(name, record))

    def attach(self, name: str, data: bytes, media_type: str) -> None:
        """Add an MCAP attachment (e.g. the spec file)."""
        now = time.time_ns()
        self._locked_io(lambda: self._writer.add_attachment(
            create_time=now, log_time=now, name=name, media_type=media_type, data=bytes(data)))

    @property
    def frame_stats(self) -> dict[str, FrameStats]:
        """E2E counts so far, per direction ("rx" from the drive, "tx" from the bench)."""
        return self._classifier.stats

    def finish(self) -> None:
        """Write everything pending, the E2E stats and the summary; close the file."""
        with self._lock:
            if self._finished:
                return
            self._finished = True
            self._closed = True
        self._stopping = True
        self._wake.set()
        self._thread.join()
        try:
            with self._io_lock:
                self._process(self._take_pending())
                self._writer.add_metadata(schemas.METADATA_E2E,
                                          stats_metadata(self._classifier.stats))
                self._writer.finish()
        except Exception as exc:  # disk full and the like
            self._error = self._error or exc
        finally:
            self._file.close()
        if self._error is not None:
            raise RecordingError(f"recording {self.path} failed: {self._error}") from self._error

    def stop(self) -> None:
        self.finish()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()

    # -- writer thread ---------------------------------------------------------
    def _locked_io(self, action: Any) -> None:
        with self._io_lock:
            if self._file.closed:
                raise RecordingError(f"recording {self.path} is already finished")
            try:
                action()
            except Exception as exc:
                raise RecordingError(f"cannot write to {self.path}: {exc}") from exc

    def _take_pending(self) -> list[Any]:
        with self._lock:
            batch, self._pending = self._pending, []
        return batch

    def _run(self) -> None:
        while not self._stopping:
            self._wake.wait(POLL_S)
            self._wake.clear()
            try:
                with self._io_lock:
                    self._process(self._take_pending())
                    self._flush_if_old()
            except Exception as exc:
                self._error = exc
                with self._lock:
                    self._closed = True
                    self._pending = []
                return

    def _flush_if_old(self) -> None:
        if self._chunk_first_log is None:
            return
        if time.monotonic() - self._chunk_opened >= self.chunk_interval_s - POLL_S:
            self._writer.flush()
            self._chunk_first_log = None

    def _open_chunk_for(self, log_ns: int, records: list[_Record] | None = None) -> None:
        """Start a new chunk if ``log_ns`` is an interval away from the chunk's first
        message (``records`` not yet written are written into the old chunk first)."""
        first = self._chunk_first_log
        if first is None:
            self._chunk_first_log = log_ns
            self._chunk_opened = time.monotonic()
        elif log_ns - first >= self._interval_ns or first - log_ns >= self._interval_ns:
            if records:
                self._add_records(records)
                records.clear()
            self._writer.flush()
            self._chunk_first_log = log_ns
            self._chunk_opened = time.monotonic()

    def _process(self, batch: list[Any]) -> None:
        """Classify, decode and write a batch in arrival order.

        E2E checks and decoding run over the whole batch with numpy
        (:meth:`FrameClassifier.classify_batch`, :meth:`Codec.decode_rows`,
        :meth:`MessageDecoder.jsons`); what is written is what one-frame-at-a-time
        processing writes, record for record.
        """
        if not batch:
            return
        msgs: list[can.Message] = [m for m in batch if not isinstance(m, _PendingEvent)]
        n = len(msgs)
        ids = [m.arbitration_id for m in msgs]
        datas = [bytes(m.data) for m in msgs]
        is_rx = [m.is_rx for m in msgs]
        ext = [m.is_extended_id for m in msgs]
        skip = [m.is_error_frame or m.is_remote_frame for m in msgs]
        flags = [schemas.pack_flags(m.is_extended_id, m.is_rx, m.is_remote_frame,
                                    m.is_error_frame, m.is_fd, m.bitrate_switch,
                                    m.error_state_indicator) for m in msgs]
        codes, lost, rows_by_id = self._classifier.classify_batch(is_rx, ids, ext, datas, skip)
        usable = np.isin(codes, USABLE_CODES)
        publish: list[int | None] = [None] * n
        jsons: list[bytes | None] = [None] * n
        self._decode_batch(ids, datas, codes, lost, usable, rows_by_id, publish, jsons)
        records: list[_Record] = []  # written in runs (FastWriter.add_messages)
        add = records.append
        pack = schemas.RAW_HEADER.pack
        raw_channel = self._raw_channel
        decoded_channels = self._decoded_channels
        drive_flag = schemas.FLAG_DRIVE_TIME
        k = 0
        for item in batch:
            if isinstance(item, _PendingEvent):
                self._open_chunk_for(item.log_ns, records)
                add((self._events_channel, item.log_ns, item.data, item.publish_ns, 0))
                continue
            ts = item.timestamp
            log_ns = int(ts * 1e9) if ts else time.time_ns()
            self._open_chunk_for(log_ns, records)
            fid = ids[k]
            publish_ns = publish[k]
            flag = flags[k]
            if publish_ns is None:
                publish_ns = log_ns
            else:
                flag |= drive_flag
            seq = self._sequence
            self._sequence = (seq + 1) & 0xFFFFFFFF
            add((raw_channel, log_ns, pack(fid, flag, item.dlc) + datas[k], publish_ns, seq))
            decoded = jsons[k]
            if decoded is not None:
                add((decoded_channels[fid], log_ns, decoded, publish_ns, seq))
            self.frames_written += 1
            k += 1
        self._add_records(records)

    def _add_records(self, records: list[_Record]) -> None:
        bulk = getattr(self._writer, "add_messages", None)
        if bulk is not None:
            bulk(records)
            return
        for record in records:  # the stock mcap Writer
            self._writer.add_message(*record)

    def _decode_batch(self, ids: list[int], datas: list[bytes], codes: npt.NDArray[np.int8],
                      lost: npt.NDArray[np.int64], usable: npt.NDArray[np.bool_],
                      rows_by_id: dict[int, tuple[npt.NDArray[np.intp], npt.NDArray[np.uint8]]],
                      publish: list[int | None], jsons: list[bytes | None]) -> None:
        """Fill ``jsons`` (decoded record) and ``publish`` (drive time in ns) of usable frames."""
        raw_time = [0] * len(ids)
        groups: list[tuple[MessageDecoder, npt.NDArray[np.intp], list[list[Any]] | None]] = []
        for fid, (rows_index, rows) in rows_by_id.items():
            dec = self._decoders[fid]
            keep = usable[rows_index]
            index = rows_index[keep]
            if index.size == 0:
                continue
            columns: list[list[Any]] | None = None
            if dec.template is not None or dec.time_kind != TIME_NONE:
                decoded, _ = self.codec.decode_rows(dec.name, rows[keep])
                columns = [decoded[f.name].tolist() for f in dec.fields]
                if dec.time_kind != TIME_NONE:
                    times = (decoded[DRIVE_TIME_SIGNAL if dec.time_kind == TIME_FULL
                                     else DRIVE_TIME_LOW_SIGNAL]).tolist()
                    for i, t in zip(index.tolist(), times, strict=True):
                        raw_time[i] = t
            groups.append((dec, index, columns))
        # drive times: one running reference over the frames in arrival order
        kinds = {fid: self._decoders[fid] for fid in rows_by_id}
        for i in np.flatnonzero(usable).tolist():
            dec = kinds[ids[i]]
            if dec.time_kind != TIME_NONE:
                drive_us = self._drive_time(dec.time_kind, raw_time[i], dec.time_bits)
                if drive_us is not None:
                    publish[i] = drive_us * 1000
        names = [c.value for c in CHECKS]
        for dec, index, columns in groups:
            positions = index.tolist()
            drive = [None if (p := publish[i]) is None else p // 1000
                     for i in positions]
            checks = [names[c] for c in codes[index].tolist()]
            lost_list = lost[index].tolist()
            if dec.template is not None and columns is not None:
                out = dec.jsons(columns, drive, checks, lost_list)
            else:  # multiplexed (Identity): the scalar path, rare
                out = [dec.to_json(int.from_bytes(datas[i], "little"), t, c, n_lost)
                       for i, t, c, n_lost in zip(positions, drive, checks, lost_list,
                                                  strict=True)]
            for i, record in zip(positions, out, strict=True):
                jsons[i] = record

    def _drive_time(self, kind: int, raw: int, bits: int) -> int | None:
        ref = self._drive_ref_us
        if kind == TIME_FULL:
            full = raw if ref is None else extend_u32(raw, ref)
            self._drive_ref_us = full
            return full
        if ref is None:
            return None
        return place_low_bits_scalar(raw, ref, bits)

    def _register_channels(self) -> None:
        w = self._writer
        self._raw_channel = w.register_channel(
            topic=schemas.RAW_TOPIC, message_encoding=schemas.RAW_ENCODING, schema_id=0,
            metadata=dict(schemas.RAW_CHANNEL_METADATA))
        events_schema = w.register_schema(schemas.EVENTS_SCHEMA, schemas.JSONSCHEMA_ENCODING,
                                          schemas.events_json_schema())
        self._events_channel = w.register_channel(
            topic=schemas.EVENTS_TOPIC, message_encoding=schemas.JSON_ENCODING,
            schema_id=events_schema)
        self._decoded_channels: dict[int, int] = {}
        for name in self.codec.message_names:
            message = self.codec.message(name)
            schema_id = w.register_schema(schemas.decoded_schema_name(name),
                                          schemas.JSONSCHEMA_ENCODING,
                                          schemas.decoded_json_schema(message))
            self._decoded_channels[int(message.frame_id)] = w.register_channel(
                topic=schemas.decoded_topic(name), message_encoding=schemas.JSON_ENCODING,
                schema_id=schema_id)
