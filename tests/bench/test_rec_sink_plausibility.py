"""The recorder's sink rejects implausible frames from the drive as the reader does.

Frames with a valid CRC and the next counter that no drive can send (drivers/plausibility.py)
must not reach the recording's decoded channels, and the recorder's ``e2e_stats`` metadata
must count them (with their sub-reason) exactly as the reader recounts them from the raw
frames. The bounds follow the command limits of the run's metadata, in both.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader
from rec_support import telemetry_frames

from bench.recording import schemas
from bench.recording.frame_check import stats_metadata
from bench.recording.reader import Recording
from bench.recording.writer import Recorder
from drivers.codec import Codec
from drivers.e2e import counter_of, next_counter
from drivers.plausibility import PlausibilityBounds

CODEC = Codec()
FORCE_ID = CODEC.frame_id("TelemetryForce")
U32 = 1 << 32
BEYOND_NOMINAL_N = 3000.0  # above 2611 N (nominal limits), below twice it
assert PlausibilityBounds.from_limits().max_force_n < BEYOND_NOMINAL_N


def forged_traffic() -> list[can.Message]:
    """300 ms of drive traffic with two forged TelemetryForce frames (valid CRC, the next
    counter value): one half a cycle late, one with a force beyond the nominal bound."""
    frames = list(telemetry_frames(CODEC, 300, corrupt=False).frames)
    force_at = [i for i, m in enumerate(frames) if m.arbitration_id == FORCE_ID]
    # later insertion first, so the earlier index stays valid
    for k, (late_us, force) in sorted({100: (1500, 10.0), 200: (1000, BEYOND_NOMINAL_N)}
                                      .items(), reverse=True):
        genuine = frames[force_at[k]]
        drive = int(CODEC.decode(FORCE_ID, genuine.data)["DriveTime"])
        data = CODEC.encode("TelemetryForce", {"DriveTime": (drive + late_us) % U32,
                                               "Force": force},
                            next_counter(counter_of(genuine.data)))
        frames.insert(force_at[k] + 1, can.Message(
            timestamp=genuine.timestamp + 1e-6, arbitration_id=FORCE_ID, data=data,
            is_extended_id=False, is_rx=True))
    return frames


def record(path: Path, worker: str, eccentric_moment_kg_m: float | None) -> None:
    with Recorder(path, worker=worker) as recorder:
        if eccentric_moment_kg_m is not None:  # as bench/campaign_run.py writes it
            recorder.add_metadata(schemas.METADATA_RUN, {"limits": json.dumps(
                {"frequency_min_hz": 19.0, "frequency_max_hz": 23.0,
                 "eccentric_moment_kg_m": eccentric_moment_kg_m})})
        recorder.on_messages_received(forged_traffic())


def decoded_forces(path: Path) -> list[tuple[int, float]]:
    with open(path, "rb") as handle:
        return [(json.loads(m.data)["drive_time_us"], json.loads(m.data)["Force"])
                for _, channel, m in make_reader(handle).iter_messages()
                if channel.topic == schemas.decoded_topic("TelemetryForce")]


@pytest.mark.parametrize("worker", ["thread", "process"])
def test_the_sink_rejects_and_counts_implausible_frames_like_the_reader(
        tmp_path: Path, worker: str) -> None:
    path = tmp_path / "forged.mcap"
    record(path, worker, None)
    with Recording.open(path) as rec:
        stored = rec.metadata[schemas.METADATA_E2E]
        recounted = stats_metadata(rec.frame_stats)
        signals = rec.signals("TelemetryForce")
    assert stored["rx.implausible"] == "2", stored
    assert stored["rx.TelemetryForce.implausible"] == "2"
    assert stored["rx.TelemetryForce.implausible_time_off_cycle"] == "1"
    assert stored["rx.TelemetryForce.implausible_force_beyond_bound"] == "1"
    # the genuine frames that follow them, with the same counter values, are kept
    assert stored["rx.repeated"] == "0" and stored["rx.lost"] == "0", stored
    assert stored == recounted
    forces = decoded_forces(path)
    assert len(forces) == 300 == len(signals)
    assert BEYOND_NOMINAL_N not in [f for _, f in forces]
    times = [t for t, _ in forces]
    assert all(b - a == 1000 for a, b in itertools.pairwise(times)), \
        "a forged drive time reached the decoded channel"


def test_the_sink_bounds_force_by_the_run_s_command_limits(tmp_path: Path) -> None:
    path = tmp_path / "wide.mcap"
    record(path, "thread", 0.04)  # twice the nominal m r: 3000 N is within 4 m r w^2
    with Recording.open(path) as rec:
        stored = rec.metadata[schemas.METADATA_E2E]
        recounted = stats_metadata(rec.frame_stats)
    assert stored["rx.implausible"] == "1", stored
    assert stored["rx.TelemetryForce.implausible_time_off_cycle"] == "1"
    assert "rx.TelemetryForce.implausible_force_beyond_bound" not in stored
    # the 3000 N frame took the counter value; the genuine one after it is a repeat
    assert stored["rx.repeated"] == "1"
    assert stored == recounted
    assert BEYOND_NOMINAL_N in [f for _, f in decoded_forces(path)]
