"""Recorder and reader throughput, side by side with python-can's BLF writer, in one run.

    .venv/bin/python benchmarks/recording.py [--frames 200000]

The frames are the drive's real traffic mix (drivers/actuator.dbc cycle times):
per ms one TelemetryForce and one TelemetryPosition, every 10 ms TelemetrySpeed and
TelemetryCurrent, every 20 ms DriveStatus, every 50 ms CommandStatus and the bench's
Heartbeat; encoded by drivers.codec (vectorised), so every frame passes the E2E check
and gets a decoded message.

Targets (issue 4): the recorder >= 37,000 frames/s including decoding (five times a
saturated 1 Mbit/s bus, ~7,400 frames/s at 135 bits per 8-byte frame) with no frame
lost; the reader >= 1,000,000 decoded samples/s (a sample = one signal value of one
frame, E2E signals not counted), timed from opening the file to having the arrays
of every message.

The machine is shared, so each measurement is repeated (``--repeat``, default 3)
and the best time is reported, as timeit does: the minimum is the run least
disturbed by other processes.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import can
import numpy as np

from bench.recording.reader import Recording
from bench.recording.writer import Recorder
from drivers.codec import Codec

RECORDER_TARGET_FPS = 37_000
READER_TARGET_SPS = 1_000_000
# (message, period in ms, is_rx) -- cycle times from drivers/actuator.dbc GenMsgCycleTime
TRAFFIC = (("TelemetryForce", 1, True), ("TelemetryPosition", 1, True),
           ("TelemetrySpeed", 10, True), ("TelemetryCurrent", 10, True),
           ("DriveStatus", 20, True), ("CommandStatus", 50, True), ("Heartbeat", 50, False))


def make_frames(codec: Codec, n_frames: int) -> list[can.Message]:
    per_ms = sum(1 / period for _, period, _ in TRAFFIC)
    n_ms = int(n_frames / per_ms) + 1
    rng = np.random.default_rng(1)
    t_us = 1_000_000 + 1000 * np.arange(n_ms, dtype=np.int64)
    phase = 2 * np.pi * 21.5 * t_us / 1e6
    low_time = codec.wrap_field("TelemetryPosition", "DriveTimeLow", t_us)
    columns = {
        "TelemetryForce": {"DriveTime": t_us, "Force": np.round(900 * np.cos(phase), 1)},
        "TelemetryPosition": {"DriveTimeLow": low_time,
                              "Position1": (np.degrees(phase) % 359.0),
                              "Position2": ((np.degrees(phase) + 120) % 359.0)},
        "TelemetrySpeed": {"DriveTimeLow": low_time, "Speed1": 1290 + rng.normal(0, 5, n_ms),
                           "Speed2": 1290 + rng.normal(0, 5, n_ms)},
        "TelemetryCurrent": {"DriveTimeLow": low_time,
                             "Current1": rng.normal(3, 0.2, n_ms),
                             "Current2": rng.normal(3, 0.2, n_ms)},
        "DriveStatus": {"State": np.full(n_ms, 2), "Strategy": np.ones(n_ms),
                        "FaultBits": np.zeros(n_ms), "LastSequence": np.full(n_ms, 3),
                        "DriveTime": t_us},
        "CommandStatus": {"Sequence": np.full(n_ms, 3), "Kind": np.full(n_ms, 2),
                          "Result": np.zeros(n_ms), "AppliedTime": np.full(n_ms, 1_000_000)},
        "Heartbeat": {"BenchState": np.ones(n_ms)},
    }
    events: list[tuple[int, int, can.Message]] = []
    for order, (name, period, is_rx) in enumerate(TRAFFIC):
        ms = np.arange(0, n_ms, period)
        cols = {k: np.asarray(v)[ms] for k, v in columns[name].items()}
        rows = codec.encode_rows(name, cols, np.arange(ms.size))
        fid = codec.frame_id(name)
        for k, row in zip(ms.tolist(), rows, strict=True):
            events.append((k, order, can.Message(
                timestamp=1.7e9 + k * 1e-3 + order * 1e-5, arbitration_id=fid,
                is_extended_id=False, is_rx=is_rx, data=row.tobytes())))
    events.sort(key=lambda e: (e[0], e[1]))
    return [m for _, _, m in events[:n_frames]]


def bench_recorder(frames: list[can.Message], path: Path) -> float:
    start = time.perf_counter()
    recorder = Recorder(path)
    for msg in frames:
        recorder.on_message_received(msg)
    recorder.finish()
    elapsed = time.perf_counter() - start
    if recorder.frames_written != len(frames):
        raise SystemExit(f"LOST FRAMES: wrote {recorder.frames_written} of {len(frames)}")
    return elapsed


def bench_blf(frames: list[can.Message], path: Path) -> float:
    start = time.perf_counter()
    writer = can.BLFWriter(str(path))
    for msg in frames:
        writer.on_message_received(msg)
    writer.stop()
    return time.perf_counter() - start


def bench_reader(path: Path) -> tuple[float, int, int]:
    start = time.perf_counter()
    samples = frames = 0
    with Recording.open(path) as rec:
        for name in rec.codec.message_names:
            arrays = rec.signals(name)
            frames += len(arrays)
            samples += len(arrays) * len(arrays.names)
    return time.perf_counter() - start, samples, frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    codec = Codec()
    frames = make_frames(codec, args.frames)
    n = len(frames)
    with tempfile.TemporaryDirectory() as tmp:
        mcap_path, blf_path = Path(tmp) / "run.mcap", Path(tmp) / "run.blf"
        t_rec = t_blf = t_read = float("inf")
        samples = decoded_frames = 0
        for _ in range(max(1, args.repeat)):
            mcap_path.unlink(missing_ok=True)  # the recorder never writes over a file
            t_rec = min(t_rec, bench_recorder(frames, mcap_path))
            t_blf = min(t_blf, bench_blf(frames, blf_path))
            elapsed, samples, decoded_frames = bench_reader(mcap_path)
            t_read = min(t_read, elapsed)
        with Recording.open(mcap_path) as rec:
            stored = rec.frame_count
            decoded_msgs = sum(c.message_count for c in rec.channels
                               if c.topic.startswith("/can/decoded/"))
        mcap_size, blf_size = mcap_path.stat().st_size, blf_path.stat().st_size
    rec_fps, blf_fps = n / t_rec, n / t_blf
    read_sps = samples / t_read
    print(f"best of {max(1, args.repeat)} runs each")
    print(f"frames: {n} (raw stored {stored}, decoded messages {decoded_msgs}, "
          f"lost {n - stored})")
    print(f"recorder (raw + decoded JSON, zstd): {rec_fps:12,.0f} frames/s "
          f"({t_rec:.2f} s, {mcap_size / 1e6:.1f} MB)")
    print(f"python-can BLFWriter (raw only):     {blf_fps:12,.0f} frames/s "
          f"({t_blf:.2f} s, {blf_size / 1e6:.1f} MB)")
    print(f"reader into arrays:                  {read_sps:12,.0f} samples/s "
          f"({decoded_frames / t_read:,.0f} frames/s, {t_read:.2f} s)")
    print(f"ratio recorder / BLFWriter:           {rec_fps / blf_fps:.2f}")
    rec_ok = "OK" if rec_fps >= RECORDER_TARGET_FPS else "MISS"
    read_ok = "OK" if read_sps >= READER_TARGET_SPS else "MISS"
    print(f"ratio recorder / target {RECORDER_TARGET_FPS:,} frames/s: "
          f"{rec_fps / RECORDER_TARGET_FPS:.2f} {rec_ok}")
    print(f"ratio reader / target {READER_TARGET_SPS:,} samples/s: "
          f"{read_sps / READER_TARGET_SPS:.2f} {read_ok}")
    if stored != n or decoded_msgs != n:
        raise SystemExit("frames were lost")


if __name__ == "__main__":
    main()
