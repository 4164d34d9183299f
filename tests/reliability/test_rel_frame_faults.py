"""Bad frames next to a working drive: counted, reported, never used; bursts make ERROR.

A lockstep phase_step runs on the ideal virtual drive while a third endpoint on the
same python-can virtual channel injects corrupted (bad CRC), repeated, out-of-order,
wrong-length and unknown-ID frames, and a 5 ms telemetry dropout makes the counters
jump. Injections happen between time grants (the drive is idle then), so the order of
frames on the bus, and with it every count, is exact.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
import pytest
from rel_support import CODEC, FrameTap, rig, run_procedures

from bench.recording import schemas
from bench.recording.inspection import summarize
from bench.recording.reader import Recording
from bench.recording.writer import Recorder
from drivers.client import DriveClient
from procedures.registry import get_procedure
from procedures.results import Outcome
from procedures.scoring import score_recording
from procedures.spec import load_spec
from virtual_hw.ideal_model import build_ideal_drive
from virtual_hw.interface import LinkDefects

FORCE = "TelemetryForce"
MARK_FORCE_N = 1234.5  # a value the ideal drive never produces at the commanded 800 N
STEP_US = 3_040_000  # applied time of the 180 deg step of phase_step (lockstep, ideal drive)
Injection = Callable[["InjectingClient"], None]


class InjectingClient(DriveClient):
    """A DriveClient that runs planned injections once the drive time passes them."""

    plan: list[tuple[int, Injection]]
    tap: FrameTap
    injector: can.BusABC

    def advance_until(self, drive_time_us: int, *, allow_fault: bool = False) -> int:
        now = super().advance_until(drive_time_us, allow_fault=allow_fault)
        while self.plan and self.plan[0][0] <= now:
            _, inject = self.plan.pop(0)
            inject(self)
        return now


def last_force(client: InjectingClient, back: int = 0) -> can.Message:
    return client.tap.of(FORCE)[-1 - back]


def marked_force(client: InjectingClient, counter_ahead: int = 1) -> bytearray:
    """A valid TelemetryForce frame carrying the mark value, half a sample after the last."""
    last = last_force(client)
    t = int(CODEC.decode(last.arbitration_id, last.data)["DriveTime"]) + 500
    counter = ((last.data[1] & 0x0F) + counter_ahead) % 16
    return bytearray(CODEC.encode(FORCE, {"DriveTime": t, "Force": MARK_FORCE_N}, counter))


def send(client: InjectingClient, arbitration_id: int, data: bytes | bytearray, *,
         extended: bool = False) -> None:
    client.injector.send(can.Message(arbitration_id=arbitration_id, data=bytes(data),
                                     is_extended_id=extended))


def bad_crc(client: InjectingClient) -> None:
    data = marked_force(client)
    data[0] ^= 0x5A
    send(client, CODEC.frame_id(FORCE), data)


def repeated(client: InjectingClient) -> None:
    last = last_force(client)
    send(client, last.arbitration_id, last.data)


def out_of_order(client: InjectingClient) -> None:
    old = last_force(client, back=3)
    send(client, old.arbitration_id, old.data)


def wrong_length(client: InjectingClient) -> None:
    send(client, CODEC.frame_id(FORCE), marked_force(client)[:6])


def unknown_id(client: InjectingClient) -> None:
    send(client, 0x7FF, marked_force(client))


def extended_id(client: InjectingClient) -> None:
    send(client, CODEC.frame_id(FORCE), marked_force(client), extended=True)


def record(path: Path, plan: list[tuple[int, Injection]],
           link_defects: LinkDefects | None = None) -> InjectingClient:
    with rig(build_ideal_drive(), link_defects=link_defects,
             client_class=InjectingClient) as r:
        client = r.client
        assert isinstance(client, InjectingClient)
        client.plan = sorted(plan, key=lambda p: p[0])
        client.tap = FrameTap()
        client.injector = r.injector
        client.add_listener(client.tap)
        with Recorder(path) as recorder:
            client.add_listener(recorder)
            run_procedures(client, recorder, [get_procedure("phase_step")])
            client.remove_listener(recorder)
        assert not client.plan, "every planned injection ran"
        return client


KINDS: dict[str, Injection] = {
    "bad_crc": bad_crc, "repeated": repeated, "out_of_order": out_of_order,
    "wrong_length": wrong_length, "unknown_id": unknown_id, "extended_id": extended_id,
}
# 5 ms dropout at 2.0 s: 5 force + 5 position samples and the 2.000 s speed/current sample
DROPOUT = LinkDefects(dropout_start_s=2.0, dropout_duration_s=0.005)
DROPOUT_LOST = 5 + 5 + 1 + 1


@pytest.fixture(scope="module")
def faults_before_step(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, DriveClient]:
    """Every kind once, in the pre-step settle (outside every measured span)."""
    path = tmp_path_factory.mktemp("frames") / "faults.mcap"
    plan = [(1_500_000 + 100_000 * i, inject) for i, inject in enumerate(KINDS.values())]
    client = record(path, plan, DROPOUT)
    return path, client


def test_each_bad_frame_is_counted_exactly_by_client_recorder_and_reader(
        faults_before_step: tuple[Path, DriveClient]) -> None:
    path, client = faults_before_step
    expected = {"bad_crc": 1, "repeated": 1, "out_of_order": 1, "wrong_length": 1,
                "unknown_id": 2, "lost": DROPOUT_LOST}
    live = client.stats.as_dict()
    with Recording.open(path) as rec:
        recorded = rec.frame_stats["rx"].as_dict()
        meta = rec.metadata.get(schemas.METADATA_E2E, {})
    for key, count in expected.items():
        assert live[key] == count, (key, live)
        assert recorded[key] == count, (key, recorded)
    assert client.stats.per_message[FORCE]["repeated"] == 1
    assert client.stats.per_message["0x7FF"]["unknown_id"] == 1
    assert meta, "the recorder stores its E2E counts as metadata"


def test_bad_frames_are_reported_by_inspect(faults_before_step: tuple[Path, DriveClient]) -> None:
    path, _ = faults_before_step
    line = next(li for li in summarize(path) if li.strip().startswith("rx:"))
    for word in ("bad_crc 1", "repeated 1", "out_of_order 1", "wrong_length 1",
                 "unknown_id 2", f"lost {DROPOUT_LOST}"):
        assert word in line, (word, line)


def test_refused_frames_never_reach_the_data(faults_before_step: tuple[Path, DriveClient]) -> None:
    path, client = faults_before_step
    live = client.telemetry()
    assert live.force.force_n.size > 1000
    assert not np.any(np.isclose(live.force.force_n, MARK_FORCE_N, atol=0.05))
    with Recording.open(path) as rec:
        force = rec.signals(FORCE)
        assert not np.any(np.isclose(force["Force"], MARK_FORCE_N, atol=0.05))
        t = force.drive_time_us
        assert np.all(np.diff(t) > 0), "no repeated or out-of-order sample used"
        # every injected frame sat half a sample off the 1 ms grid: none is in the data
        assert np.all(t % 1000 == 0)
        # the dropout is a 6 ms hole (5 samples missing), everything else is contiguous
        gaps = np.diff(t)
        assert int(np.count_nonzero(gaps != 1000)) == 1
        assert int(gaps.max()) == 6000


def test_faults_outside_measured_spans_leave_the_verdicts_alone(
        faults_before_step: tuple[Path, DriveClient]) -> None:
    path, _ = faults_before_step
    scored = score_recording(path, load_spec())
    outcomes = {m.name: m.outcome for p in scored.procedures for m in p.measurements}
    assert outcomes == {"settling_time": Outcome.PASS, "phase_error": Outcome.PASS}


def test_a_burst_of_bad_frames_in_a_span_turns_its_measurements_into_error(
        tmp_path: Path) -> None:
    path = tmp_path / "burst.mcap"
    burst_at = STEP_US + 1_500_000  # inside settling [0, 2] s and steady state [1, 2] s
    plan: list[tuple[int, Injection]] = [(burst_at + 100_000 * (i // 5), bad_crc)
                                         for i in range(10)]
    client = record(path, plan)
    assert client.stats.bad_crc == 10
    scored = score_recording(path, load_spec())
    results = [m for p in scored.procedures for m in p.measurements]
    assert {m.name for m in results} == {"settling_time", "phase_error"}
    for m in results:
        assert m.outcome is Outcome.ERROR, m
        assert "10 frame(s) failed" in m.reason, m.reason
