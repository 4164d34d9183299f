"""Counter classification speed: a stuck counter against a clean stream, in one run.

    .venv/bin/python benchmarks/counter_classification.py [--frames 1000000] [--repeat 3]

Classifies ``--frames`` rolling counters of one stream with
:func:`drivers.e2e.check_counter_rows` (what the recorder, the reader and the drive
client run) for: a clean stream; a clean stream with a loss every 100 frames; a counter
stuck after the first frame (every later frame repeated); a counter stuck out of order
(a jump back, then stuck); and a random faulty stream (5 % of the frames repeated, back
or jumping). Also the recorder's whole E2E path (:class:`FrameClassifier`, CRC and
counters) on the clean and the stuck stream of TelemetryForce frames.

Target (issue 11): the stuck stream of 1,000,000 frames in under 1 s; the ratio to the
clean stream is printed (measured side by side, best of ``--repeat``: the machine is
shared, the minimum is the run least disturbed).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from bench.recording.frame_check import FrameClassifier
from drivers.codec import Codec
from drivers.e2e import COUNTER_MODULO, CounterTracker, check_counter_rows

TARGET_STUCK_S = 1.0


def streams(n: int, seed: int = 1) -> dict[str, npt.NDArray[np.int64]]:
    rng = np.random.default_rng(seed)
    clean = np.arange(n, dtype=np.int64) % COUNTER_MODULO
    lossy = (np.arange(n, dtype=np.int64) + np.arange(n) // 100) % COUNTER_MODULO
    stuck = np.full(n, 5, dtype=np.int64)
    stuck_back = np.concatenate([clean[:8], np.full(n - 8, 15, dtype=np.int64)])
    faulty = clean.copy()
    hits = rng.random(n) < 0.05
    faulty[hits] = rng.integers(0, COUNTER_MODULO, int(hits.sum()))
    return {"clean": clean, "loss every 100": lossy, "stuck (repeated)": stuck,
            "stuck out of order": stuck_back, "random 5 % faults": faulty}


def best_of(repeat: int, work: Callable[[], object]) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    return min(times)


def force_frames(codec: Codec, counters: npt.NDArray[np.int64]) -> npt.NDArray[np.uint8]:
    n = counters.shape[0]
    rows = codec.encode_rows("TelemetryForce", {"DriveTime": np.arange(n) * 1000,
                                                "Force": np.zeros(n)}, counters)
    payload = np.zeros((n, 8), dtype=np.uint8)
    payload[:, : rows.shape[1]] = rows
    return payload


def classify_recorded(codec: Codec, payload: npt.NDArray[np.uint8]) -> None:
    n = payload.shape[0]
    ids = np.full(n, codec.frame_id("TelemetryForce"), dtype=np.int64)
    no = np.zeros(n, dtype=bool)
    FrameClassifier(codec).classify_frames(ids, no, ~no, no, np.full(n, 8, dtype=np.int64),
                                           payload[:, :2], payload, {})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    n = args.frames
    results: dict[str, float] = {}
    for name, counters in streams(n).items():
        results[name] = best_of(args.repeat,
                                lambda c=counters: check_counter_rows(CounterTracker(), c))
    clean = results["clean"]
    print(f"check_counter_rows, {n:,} frames of one stream (best of {args.repeat}):")
    for name, seconds in results.items():
        print(f"  {name:<20} {seconds * 1e3:9.1f} ms  {n / seconds / 1e6:7.1f} M frames/s  "
              f"x{seconds / clean:6.2f} the clean stream")
    codec = Codec()
    all_streams = streams(n)
    recorded: dict[str, float] = {}
    for name in ("clean", "stuck (repeated)"):
        payload = force_frames(codec, all_streams[name])
        recorded[name] = best_of(args.repeat, lambda p=payload: classify_recorded(codec, p))
    print(f"FrameClassifier.classify_frames (CRC + counters), {n:,} TelemetryForce frames:")
    for name, seconds in recorded.items():
        print(f"  {name:<20} {seconds * 1e3:9.1f} ms  x{seconds / recorded['clean']:6.2f} "
              f"the clean stream")
    stuck = results["stuck (repeated)"]
    verdict = "meets" if stuck < TARGET_STUCK_S else "MISSES"
    print(f"stuck counter: {stuck:.3f} s for {n:,} frames, {verdict} the target "
          f"< {TARGET_STUCK_S:g} s; stuck / clean = {stuck / clean:.2f}")


if __name__ == "__main__":
    main()
