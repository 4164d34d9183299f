"""Forged TelemetryForce frames with valid CRCs during a lockstep ``bench run`` (issue 12).

A second node on the embedded actuator's in-process bus watches the drive and, right
after the end-of-grant DriveStatus that passes each target drive time, sends one forged
TelemetryForce frame with a valid CRC and the next counter value:

* 1.0 s after the amplitude step: DriveTime 2,142,673,206 us (issue 12: it made the
  client skip the settle and the whole observation). Implausible: refused by the client
  (its drive time does not jump) and by the reader;
* 1.6 s after the step: the next sample's drive time and counter and -2610 N, within the
  physical bound (2611 N): it passes every frame check. Unprotected, it turned PASS
  0.094 s into FAIL 1.66 s; the scorer's fits leave it out as an outlier.

The forged frame normally reaches the bench before the drive's next burst (the bench
grants the next 100 ms only after it has handled the DriveStatus); if the bench is
faster, the frame arrives behind the drive's next frames and is refused by the counter
(repeated / out of order). Either way the verdict stays right and the reason names what
was not used.
"""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import can
import pytest
from click.testing import CliRunner

from bench.cli import cli
from bench.recording import schemas
from bench.recording.frame_check import stats_metadata
from bench.recording.reader import Recording
from drivers.codec import Codec
from drivers.plausibility import PlausibilityBounds
from virtual_hw.inprocess_bus import INTERFACE_NAME, open_endpoints

CODEC = Codec()
FORCE_ID = CODEC.frame_id("TelemetryForce")
STATUS_ID = CODEC.frame_id("DriveStatus")
COMMAND_ID = CODEC.frame_id("ForceCommand")
STEP_AMPLITUDE_N = 800.0  # amplitude_step: 500 -> 800 N (procedures/table4.toml)
BOGUS_DRIVE_TIME_US = 2_142_673_206  # issue 12
IN_BOUNDS_N = -0.9995 * PlausibilityBounds.from_limits().max_force_n  # -2610 N


class Forger(threading.Thread):
    """The second node: forges one TelemetryForce frame after each target drive time."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.stop = threading.Event()
        self.step_us: int | None = None  # drive time when the step command was seen
        self.sent: list[tuple[str, int, float]] = []  # (kind, drive time, force)
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # reported by the test
            self.error = exc

    def _channel(self) -> str | None:
        while not self.stop.is_set():
            found = [c for c in open_endpoints() if c.startswith("virtual-actuator-")]
            if found:
                return found[0]
            time.sleep(0.001)
        return None

    def _run(self) -> None:
        channel = self._channel()
        if channel is None:
            return
        bus = can.Bus(interface=INTERFACE_NAME, channel=channel)
        try:
            plan = [("bogus drive time", 1_000_000), ("in-bounds force", 1_600_000)]
            last: tuple[int, int, float] | None = None  # counter, drive time, force
            while plan and not self.stop.is_set():
                msg = bus.recv(0.05)
                if msg is None or msg.is_error_frame:
                    continue
                if msg.arbitration_id == COMMAND_ID and last is not None:
                    if CODEC.decode(COMMAND_ID, msg.data)["Amplitude"] == STEP_AMPLITUDE_N:
                        self.step_us = last[1]
                elif msg.arbitration_id == FORCE_ID:
                    values = CODEC.decode(FORCE_ID, msg.data)
                    last = (msg.data[1] & 0x0F, int(values["DriveTime"]), values["Force"])
                elif msg.arbitration_id == STATUS_ID and last is not None \
                        and self.step_us is not None:
                    kind, after_us = plan[0]
                    if last[1] < self.step_us + after_us:
                        continue
                    counter = (last[0] + 1) % 16
                    if kind == "bogus drive time":
                        drive, force = BOGUS_DRIVE_TIME_US, 100.0
                    else:  # the next sample's time, opposite to the force, in bounds
                        drive, force = last[1] + 1000, math.copysign(IN_BOUNDS_N, last[2])
                    data = CODEC.encode("TelemetryForce", {"DriveTime": drive, "Force": force},
                                        counter)
                    bus.send(can.Message(arbitration_id=FORCE_ID, data=data,
                                         is_extended_id=False))
                    self.sent.append((kind, drive, force))
                    plan.pop(0)
        finally:
            bus.shutdown()


def _run(tmp_path: Path, forger: Forger | None) -> tuple[dict, Path]:
    args = ["run", "--out", str(tmp_path), "--report", "json", "--procedure", "amplitude_step"]
    if forger is not None:
        forger.start()
    try:
        result = CliRunner().invoke(cli, args, catch_exceptions=False)
    finally:
        if forger is not None:
            forger.stop.set()
            forger.join(5.0)
    assert result.exit_code == 0, result.output
    mcap = next(tmp_path.glob("*.mcap"))
    return json.loads(mcap.with_suffix(".json").read_text()), mcap


def _settling(record: dict) -> dict:
    return next(m for p in record["procedures"] for m in p["measurements"]
                if m["name"] == "settling_time")


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> dict:
    record, mcap = _run(tmp_path_factory.mktemp("clean"), None)
    with Recording.open(mcap) as rec:
        assert rec.frame_stats["rx"].implausible == 0  # the nominal drive: none refused
    return record


def test_forged_frames_in_a_bench_run_are_not_used_and_the_verdict_stays(
        tmp_path: Path, clean: dict) -> None:
    forger = Forger()
    record, mcap = _run(tmp_path, forger)
    assert forger.error is None, forger.error
    assert [kind for kind, _, _ in forger.sent] == ["bogus drive time", "in-bounds force"]
    want, got = _settling(clean), _settling(record)
    assert want["outcome"] == "PASS" and got["outcome"] == "PASS", got
    assert abs(got["value"] - want["value"]) <= 0.002, (got, want)
    assert record["outcome"] == "PASS"
    # the reason names what was not used
    assert "rejected frame(s)" in got["reason"] and "not used" in got["reason"], got["reason"]
    with Recording.open(mcap) as rec:
        stats = rec.frame_stats["rx"]
        force = rec.signals("TelemetryForce")
        # the recorder's sink rejected and counted the same frames as the reader
        assert rec.metadata[schemas.METADATA_E2E] == stats_metadata(rec.frame_stats)
    samples = set(zip(force.drive_time_us.tolist(), force["Force"].round(1).tolist(),
                      strict=True))
    in_bounds = forger.sent[1]
    # the bogus drive time is nowhere: not in the signals, and the client did not jump to
    # it (the run completed with the procedure's whole observation: PASS above)
    assert int(force.drive_time_us.max()) < 100_000_000
    assert stats.implausible + stats.repeated + stats.out_of_order >= 2
    assert stats.bad_crc == 0
    if stats.implausible:  # the usual order: the bogus frame came before the next burst
        assert "implausible: drive time off the message's cycle 1" in got["reason"], \
            got["reason"]
    if (in_bounds[1], round(in_bounds[2], 1)) in samples:  # it passed every frame check
        assert "1 outlying sample(s) left out of the sine fits" in got["reason"], got["reason"]
        assert got["details"]["outlier_samples"] == 1
    print(f"\nforged frames: {forger.sent}; reader: implausible {stats.implausible}, "
          f"repeated {stats.repeated}, out of order {stats.out_of_order}; settling "
          f"{want['value']:.4f} s clean, {got['value']:.4f} s forged; reason: {got['reason']}")
