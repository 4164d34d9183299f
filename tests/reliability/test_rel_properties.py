"""Property-based tests: the frame decoder and the recording reader on arbitrary input.

No exception other than the project's own error types may escape:

* ``drivers.codec.Receiver.receive`` takes any python-can frame (any ID, extended or
  not, 0..8 bytes) without raising, and hands out values only for usable frames;
* ``Codec.decode_rows`` takes any array and raises nothing but ProtocolError;
* ``Recording.open`` (and reading everything from it) on arbitrary bytes, and on a
  real recording cut or with bytes flipped anywhere, raises nothing but
  BenchError (RecordingError); the file is never modified.
"""

from __future__ import annotations

import contextlib
import hashlib
import tempfile
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.errors import BenchError
from bench.recording.reader import Recording
from bench.recording.writer import Recorder
from drivers.codec import Codec, Receiver, Transmitter
from drivers.e2e import FrameCheck
from drivers.errors import DriverError, ProtocolError

CODEC = Codec()
KNOWN_IDS = [CODEC.frame_id(n) for n in CODEC.message_names]
LENGTHS = {CODEC.frame_id(n): int(CODEC.message(n).length) for n in CODEC.message_names}
PROPERTY = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])

frame_ids = st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x7FF))
payloads = st.binary(min_size=0, max_size=8)


@PROPERTY
@given(st.lists(st.tuples(frame_ids, payloads, st.booleans()), min_size=1, max_size=60))
def test_receiver_takes_any_frame_and_never_hands_out_refused_values(
        frames: list[tuple[int, bytes, bool]]) -> None:
    rx = Receiver(CODEC)
    for frame_id, data, extended in frames:
        msg = can.Message(arbitration_id=frame_id, data=data, is_extended_id=extended)
        got = rx.receive(msg)
        assert (got.signals is not None) == got.check.usable
        if extended or frame_id not in KNOWN_IDS:
            assert got.check is FrameCheck.UNKNOWN_ID
        if got.check.usable:  # only well-formed frames of the DBC carry values
            assert CODEC.check(frame_id, data) is FrameCheck.OK
    counted = rx.stats.ok + rx.stats.errors
    assert counted == len(frames)


@PROPERTY
@given(st.lists(st.tuples(st.sampled_from(KNOWN_IDS), st.integers(0, 15), st.binary(
    min_size=8, max_size=8)), min_size=1, max_size=40))
def test_receiver_with_valid_crc_and_any_counter_sequence(
        frames: list[tuple[int, int, bytes]]) -> None:
    """Frames with a correct CRC but arbitrary counters and contents (a confused sender)."""
    from drivers.e2e import crc8

    rx = Receiver(CODEC)
    for frame_id, counter, body in frames:
        length = LENGTHS[frame_id]
        data = bytearray(body[:length])
        data[1] = (data[1] & 0xF0) | counter
        data[0] = crc8(frame_id, bytes(data[1:]))
        try:
            got = rx.receive(can.Message(arbitration_id=frame_id, data=bytes(data),
                                         is_extended_id=False))
        except ProtocolError:
            continue  # e.g. a multiplexer page the DBC does not define: refused, typed
        assert got.check in (FrameCheck.OK, FrameCheck.LOST_BEFORE, FrameCheck.REPEATED,
                             FrameCheck.OUT_OF_ORDER)


@PROPERTY
@given(st.sampled_from(CODEC.message_names), st.integers(0, 5), st.integers(0, 10),
       st.integers(1, 3), st.integers(0, 2**32 - 1))
def test_decode_rows_raises_only_protocol_error(name: str, rows: int, cols: int, ndim: int,
                                               seed: int) -> None:
    rng = np.random.default_rng(seed)
    shape = (rows, cols) if ndim == 2 else ((rows,) if ndim == 1 else (rows, cols, 2))
    array = rng.integers(0, 256, size=shape, dtype=np.uint8)
    try:
        columns, crc_ok = CODEC.decode_rows(name, array)
    except ProtocolError:
        return
    assert crc_ok.shape == (rows,)
    assert all(len(v) == rows for v in columns.values())


def read_everything(path: Path) -> None:
    """Open a recording and touch every reading API; only BenchError may escape."""
    with Recording.open(path) as rec:
        _ = rec.metadata, rec.attachments, rec.channels, rec.duration_s, rec.warnings
        rec.events()
        rec.frame_stats  # noqa: B018 (property with work behind it)
        sum(1 for _ in rec.frames())
        for name in rec.message_names():
            rec.signals(name)


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@PROPERTY
@given(st.binary(min_size=0, max_size=4096), st.booleans())
def test_reader_on_arbitrary_bytes_raises_only_bench_errors(data: bytes, magic: bool) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "arbitrary.mcap"
        path.write_bytes((b"\x89MCAP0\r\n" if magic else b"") + data)
        before = digest(path)
        with contextlib.suppress(BenchError):
            read_everything(path)
        assert digest(path) == before


@pytest.fixture(scope="module")
def real_recording(tmp_path_factory: pytest.TempPathFactory) -> Iterator[bytes]:
    path = tmp_path_factory.mktemp("prop") / "real.mcap"
    tx = Transmitter(CODEC)
    with Recorder(path, chunk_interval_s=0.05) as rec:
        rec.event("run_start", drive_time_us=0)
        for i in range(1, 400):
            msg = tx.message("TelemetryForce", {"DriveTime": 1000 * i, "Force": 0.5 * i})
            msg.timestamp = 1_700_000_000.0 + i * 1e-3
            msg.is_rx = True
            rec.on_message_received(msg)
            if i % 100 == 0:
                status = tx.message("DriveStatus", {"DriveTime": 1000 * i, "State": 2})
                status.timestamp, status.is_rx = msg.timestamp, True
                rec.on_message_received(status)
        rec.event("run_end", drive_time_us=399_000)
    yield path.read_bytes()


@PROPERTY
@given(st.data())
def test_reader_on_cut_or_corrupted_recordings_raises_only_bench_errors(
        real_recording: bytes, data: st.DataObject) -> None:
    blob = bytearray(real_recording)
    cut = data.draw(st.integers(0, len(blob)), label="cut")
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(blob) - 1), st.integers(1, 255)),
                               max_size=6), label="flips")
    for pos, mask in flips:
        blob[pos] ^= mask
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "damaged.mcap"
        path.write_bytes(bytes(blob[:cut]) if data.draw(st.booleans(), label="do_cut")
                         else bytes(blob))
        before = digest(path)
        try:
            read_everything(path)
        except BenchError:
            pass
        except DriverError as exc:  # pragma: no cover - reported as a failure below
            pytest.fail(f"a driver error escaped the reader: {exc!r}")
        assert digest(path) == before
