"""The record stream between the recorder and its sink worker."""

from __future__ import annotations

import io

import pytest

from bench.errors import RecordingError
from bench.recording import sink_wire as wire
from drivers.e2e import FrameStats


def stream(*records: bytes) -> io.BytesIO:
    return io.BytesIO(b"".join(records))


def test_records_read_back_in_order() -> None:
    s = stream(wire.json_record(wire.INIT, {"path": "x.mcap"}),
               wire.event_record(5, -7, b'{"kind":"k"}'),
               wire.attach_record("spec/t.toml", b"\x00\x01", "application/toml", 11, 12),
               wire.record(wire.FINISH))
    kind, body = wire.read_record(s) or (0, b"")
    assert kind == wire.INIT and wire.parse_json(body, "INIT") == {"path": "x.mcap"}
    kind, body = wire.read_record(s) or (0, b"")
    assert kind == wire.EVENT and wire.parse_event(body) == (5, -7, b'{"kind":"k"}')
    kind, body = wire.read_record(s) or (0, b"")
    head, data = wire.parse_attach(body)
    assert kind == wire.ATTACH and data == b"\x00\x01"
    assert head == {"name": "spec/t.toml", "media_type": "application/toml",
                    "create_time": 11, "log_time": 12}
    assert wire.read_record(s) == (wire.FINISH, b"")
    assert wire.read_record(s) is None


@pytest.mark.parametrize("cut", [1, 3, 5, 9])
def test_a_cut_record_is_the_end_of_the_stream(cut: int) -> None:
    data = wire.event_record(1, 2, b"0123456789")
    s = stream(wire.record(wire.FINISH), data[:cut])
    assert wire.read_record(s) == (wire.FINISH, b"")
    assert wire.read_record(s) is None


def test_an_unknown_kind_is_refused_by_name() -> None:
    with pytest.raises(RecordingError, match=r"expected a record kind.*but got 99"):
        wire.read_record(io.BytesIO(wire.HEADER.pack(99, 0)))


@pytest.mark.parametrize(("parse", "body", "message"), [
    (lambda b: wire.parse_json(b, "INIT"), b"{not json", "expected a JSON INIT record"),
    (lambda b: wire.parse_json(b, "INIT"), b"[1, 2]", "expected a JSON object for INIT"),
    (wire.parse_event, b"\x00" * 15, "expected an event record of at least 16 bytes"),
    (wire.parse_attach, b"\x01", "expected an attachment record of at least 4 bytes"),
])
def test_malformed_bodies_are_named(parse, body: bytes, message: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(RecordingError, match=message):
        parse(body)


def test_report_round_trip_keeps_the_stats() -> None:
    stats = {"rx": FrameStats(ok=10, lost=2, bad_crc=1,
                              per_message={"TelemetryForce": {"ok": 10, "lost": 2}}),
             "tx": FrameStats(ok=3)}
    report = wire.SinkReport(13, stats, None)
    back = wire.SinkReport.from_line(report.to_line())
    assert back == report
    assert back.stats["rx"].errors == 1
    failed = wire.SinkReport.from_line(wire.SinkReport(error="disk full").to_line())
    assert failed.error == "disk full" and failed.frames_written == 0


def test_a_garbled_report_is_an_error() -> None:
    with pytest.raises(RecordingError, match="sink report"):
        wire.SinkReport.from_line(b'{"stats": {"rx": {"nonsense": 1}}}')
