"""Reader: arrays equal cantools, E2E stats, truncation at any byte, bad files, recover."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer
from rec_support import telemetry_frames

from bench.errors import RecordingError
from bench.recording import schemas
from bench.recording.reader import Recording
from bench.recording.recover import recover
from bench.recording.writer import Recorder
from drivers.codec import Codec, Receiver, load_database_string
from drivers.plausibility import stream_rules


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory, codec: Codec) -> tuple[Path, list]:
    fs = telemetry_frames(codec, 1200)
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    with Recorder(path, chunk_interval_s=0.1) as recorder:
        recorder.add_metadata(schemas.METADATA_DUT, {"serial": "42"})
        recorder.attach("spec.toml", b"x = 1\n", "application/toml")
        for msg in fs.frames:
            recorder.on_message_received(msg)
    return path, list(fs.frames)


def test_signals_equal_cantools_and_receiver(recording: tuple[Path, list], codec: Codec) -> None:
    path, frames = recording
    # the reader also checks the plausibility of the drive's streams (nominal limits)
    receivers = {True: Receiver(codec, stream_rules(codec)), False: Receiver(codec)}
    expected: dict[str, list[dict[str, float]]] = {}
    for msg in frames:
        frame = receivers[msg.is_rx].receive(msg)
        if frame.signals is not None:
            expected.setdefault(frame.name, []).append(dict(frame.signals))
    with Recording.open(path) as rec:
        assert not rec.truncated and rec.warnings == []
        for name, rows in expected.items():
            arrays = rec.signals(name)
            assert len(arrays) == len(rows)
            for sig in arrays.names:
                want = np.array([r.get(sig, np.nan) for r in rows], dtype=float)
                np.testing.assert_array_equal(np.asarray(arrays[sig], dtype=float), want)
        for direction, rx_flag in (("rx", True), ("tx", False)):
            assert rec.frame_stats[direction].as_dict() == receivers[rx_flag].stats.as_dict()
        assert rec.frame_stats["rx"].bad_crc > 0 and rec.frame_stats["rx"].unknown_id > 0
        assert rec.frame_count == len(frames)


def test_drive_time_placed_on_full_timeline(recording: tuple[Path, list]) -> None:
    path, _ = recording
    with Recording.open(path) as rec:
        force = rec.signals("TelemetryForce")
        pos = rec.signals("TelemetryPosition")
        assert np.all(np.diff(force.drive_time_us) > 0)
        assert force.drive_time_us[-1] - force.drive_time_us[0] == 1199 * 1000
        np.testing.assert_array_equal(pos.drive_time_us, force.drive_time_us)
        speed = rec.signals("TelemetrySpeed")
        assert speed.drive_time_us[-1] > 1 << 32
        window = rec.signals("TelemetryForce", start_us=int(force.drive_time_us[100]),
                             end_us=int(force.drive_time_us[199]))
        assert len(window) == 100
        ident = rec.signals("Identity")
        assert np.nanmax(ident["SerialNumber"]) == 123456
        assert np.isnan(ident["SerialNumber"][0])  # page 0 has no serial
        with pytest.raises(RecordingError, match="expected a message"):
            rec.signals("NoSuchMessage")


def test_frames_are_the_original_frames(recording: tuple[Path, list]) -> None:
    path, frames = recording
    with Recording.open(path) as rec:
        back = list(rec.frames())
        assert rec.metadata[schemas.METADATA_DUT] == {"serial": "42"}
        assert rec.attachments["spec.toml"] == b"x = 1\n"
        assert {c.topic for c in rec.channels if c.message_count} >= {
            schemas.RAW_TOPIC, "/can/decoded/TelemetryForce"}
        assert rec.duration_s == pytest.approx(1.2, abs=0.01)
    assert len(back) == len(frames)
    for a, b in zip(back, frames, strict=True):
        assert (a.arbitration_id, bytes(a.data), a.is_rx, a.is_extended_id, a.dlc) == (
            b.arbitration_id, bytes(b.data), b.is_rx, b.is_extended_id, b.dlc)
        assert a.timestamp == pytest.approx(b.timestamp, abs=1e-6)


def _check_cut(full: bytes, cut: int, tmp: Path, total_frames: int, recover_too: bool) -> None:
    broken = tmp / f"cut{cut}.mcap"
    broken.write_bytes(full[:cut])
    try:
        rec = Recording.open(broken)
    except RecordingError as exc:  # only when not even one record is complete
        assert cut <= 8 + 9 + 20 or "truncated" in str(exc) or "magic" in str(exc), str(exc)
        assert "\n" not in str(exc)
        return
    with rec:
        assert rec.truncated
        assert rec.warnings and any("truncated" in w or "summary" in w for w in rec.warnings)
        n = rec.frame_count
        assert n <= total_frames
        stats = rec.frame_stats
        assert sum(s.ok for s in stats.values()) <= total_frames
        rec.signals("TelemetryForce")
    assert broken.read_bytes() == full[:cut]  # never modified
    if recover_too:
        fixed = tmp / f"fixed{cut}.mcap"
        fixed.unlink(missing_ok=True)  # hypothesis may draw a cut twice; recover never overwrites
        recover(broken, fixed)
        with Recording.open(fixed) as rec2:
            assert not rec2.truncated
            assert rec2.frame_count == n


def test_truncation_at_many_cut_points(recording: tuple[Path, list], tmp_path: Path) -> None:
    path, frames = recording
    full = path.read_bytes()
    cuts = sorted(set(np.linspace(0, len(full) - 1, 120).astype(int).tolist())
                  | set(range(0, 40)) | {len(full) - k for k in range(1, 30)})
    for i, cut in enumerate(cuts):
        if cut == 0:
            continue
        _check_cut(full, cut, tmp_path, len(frames), recover_too=i % 10 == 0)


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fraction=st.floats(min_value=0.0, max_value=1.0, exclude_max=True))
def test_truncation_at_arbitrary_byte(recording: tuple[Path, list], tmp_path: Path,
                                      fraction: float) -> None:
    path, frames = recording
    full = path.read_bytes()
    cut = max(1, int(fraction * len(full)))
    _check_cut(full, cut, tmp_path, len(frames), recover_too=True)


def test_partial_data_is_a_prefix(recording: tuple[Path, list], tmp_path: Path) -> None:
    path, frames = recording
    full = path.read_bytes()
    broken = tmp_path / "half.mcap"
    broken.write_bytes(full[: len(full) // 2])
    with Recording.open(broken) as rec:
        back = list(rec.frames())
        assert 0 < len(back) < len(frames)
        assert [bytes(m.data) for m in back] == [bytes(m.data) for m in frames[: len(back)]]
        assert any("readable data ends at +" in w for w in rec.warnings)
    with open(path, "rb") as handle:
        summary = make_reader(handle).get_summary()
    assert summary is not None
    chunk = summary.chunk_indexes[3]
    broken.write_bytes(full[: chunk.chunk_start_offset + chunk.chunk_length // 2])
    with Recording.open(broken) as rec:
        span = (chunk.message_end_time - chunk.message_start_time) / 1e9
        assert any(f"cut chunk held {span:.3f} s of messages" in w for w in rec.warnings)
        assert any("bytes are an incomplete chunk" in w for w in rec.warnings)


def test_bad_files(tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    text = tmp_path / "text.mcap"
    text.write_text("timestamp,id,data\n1,2,3\n")
    with pytest.raises(RecordingError, match="empty"):
        Recording.open(empty)
    with pytest.raises(RecordingError, match="expected an MCAP recording"):
        Recording.open(text)
    with pytest.raises(RecordingError, match="not found"):
        Recording.open(tmp_path / "missing.mcap")
    with pytest.raises(RecordingError, match="directory"):
        Recording.open(tmp_path)


def test_unknown_channels_and_missing_dbc(tmp_path: Path) -> None:
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as handle:
        writer = Writer(handle)
        writer.start()
        schema = writer.register_schema("x.Pose", "jsonschema", b"{}")
        channel = writer.register_channel("/robot/pose", "json", schema)
        for i in range(10):
            writer.add_message(channel, i * 1000, json.dumps({"x": i}).encode(), i * 1000)
        writer.finish()
    with Recording.open(path) as rec:
        assert any("unknown channel" in w and "/robot/pose" in w for w in rec.warnings)
        assert any("no DBC attached" in w for w in rec.warnings)
        assert rec.frame_count == 0
        assert len(rec.signals("TelemetryForce")) == 0
        assert rec.channels[0].message_count == 10


def test_attached_dbc_is_used(tmp_path: Path, codec: Codec) -> None:
    text = codec.database.as_dbc_string().replace("SG_ Force ", "SG_ Thrust ")
    custom = Codec(load_database_string(text))
    path = tmp_path / "custom.mcap"
    with Recorder(path, codec=custom, dbc_text=text) as recorder:
        for msg in telemetry_frames(codec, 20, corrupt=False).frames:  # same bit layout
            recorder.on_message_received(msg)
    with Recording.open(path) as rec:
        thrust = rec.signals("TelemetryForce")
        assert "Thrust" in thrust.names and "Force" not in thrust.names
        assert len(thrust) == 20
        assert rec.warnings == []
