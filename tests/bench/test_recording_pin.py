"""Pin of a fixed lockstep recording: refactors keep the recorded content.

A lockstep run is deterministic in drive time, so every message of its recording
(data and drive time) is fixed by the code. This test runs the same short campaign
through ``bench run`` and compares a digest per stream with tests/pins/. Host times
are left out (log times, the publish time of bench-to-drive frames, the run's start
metadata), and so are Heartbeat frames: the heartbeat is paced by the wall clock on
purpose (it proves the bench is alive), so how many are sent in a lockstep run
depends on the machine's speed; in lockstep a valid grant counts as a heartbeat, so
they change nothing the drive does.

A change that alters the recording on purpose regenerates the pin in the same
commit (``BENCH_UPDATE_PIN=1 pytest tests/bench/test_recording_pin.py``) and says
why in its message.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
from collections import defaultdict
from pathlib import Path

from click.testing import CliRunner
from mcap.reader import make_reader

from bench.cli import cli

PIN = Path(__file__).resolve().parents[1] / "pins" / "lockstep_recording.json"
PROCEDURES = ("amplitude_step", "phase_step")
HEARTBEAT_ID = 0x40  # drivers/actuator.dbc: BO_ 64 Heartbeat
RAW_TOPIC = "/can/raw"
RX_FLAG = 0x01  # bench.recording.schemas.FLAG_RX


def _streams(path: Path) -> dict[str, tuple[int, str]]:
    """(message count, sha256) per stream: raw frames per (direction, ID), each other topic."""
    hashes: dict[str, hashlib._Hash] = defaultdict(hashlib.sha256)
    counts: dict[str, int] = defaultdict(int)
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            topic, data = channel.topic, bytes(message.data)
            if topic == RAW_TOPIC:
                frame_id, flags = struct.unpack_from("<IB", data)
                rx = bool(flags & RX_FLAG)
                if frame_id == HEARTBEAT_ID:
                    continue
                key = f"{topic}/{'rx' if rx else 'tx'}/0x{frame_id:03X}"
                # drive-to-bench frames carry their drive time as publish time
                stamp = message.publish_time if rx else 0
            elif topic == "/can/decoded/Heartbeat":
                continue
            else:
                key = topic
                decoded = json.loads(data)
                stamp = 0 if decoded.get("drive_time_us") is None else message.publish_time
            hashes[key].update(struct.pack("<qI", stamp, len(data)) + data)
            counts[key] += 1
    return {key: (counts[key], hashes[key].hexdigest()) for key in sorted(hashes)}


def _verdicts(record_path: Path) -> dict[str, object]:
    """The run's outcome and every measurement's outcome and value (9 significant digits)."""
    record = json.loads(record_path.read_text())
    out: dict[str, object] = {"outcome": record["outcome"]}
    for procedure in record["procedures"]:
        for m in procedure["measurements"]:
            value = m["value"]
            out[f"{procedure['name']}.{m['name']}"] = [
                m["outcome"], None if value is None else float(f"{value:.9g}")]
    return out


def test_lockstep_recording_content_matches_the_pin(tmp_path: Path) -> None:
    args = ["run", "--out", str(tmp_path), "--report", "json", "--dut-serial", "PIN-1"]
    for name in PROCEDURES:
        args += ["--procedure", name]
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    recordings = sorted(tmp_path.glob("*.mcap"))
    assert len(recordings) == 1
    got: dict[str, object] = {key: list(value)
                              for key, value in _streams(recordings[0]).items()}
    got["verdicts"] = _verdicts(recordings[0].with_suffix(".json"))
    if os.environ.get("BENCH_UPDATE_PIN") == "1":
        PIN.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
    want = json.loads(PIN.read_text())
    changed = {key: (want.get(key), got.get(key)) for key in sorted(set(want) | set(got))
               if want.get(key) != got.get(key)}
    assert changed == {}, f"streams that differ from the pin (pin, now): {changed}"
