"""The batched telemetry path equals the scalar one: E2E outcomes, stats, values, times."""

from __future__ import annotations

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.codec import Codec, Receiver
from drivers.drive_time import extend_u32, place_low_bits_scalar
from drivers.e2e import FRAME_CHECKS, CounterTracker, check_counter_rows
from drivers.telemetry_batch import TELEMETRY_STREAMS, TelemetryBatch
from drivers.telemetry_buffer import TelemetryStore

CODEC = Codec()
IDS = {name: CODEC.frame_id(name) for name, _, _ in TELEMETRY_STREAMS}
RINGS = {name: ring for name, ring, _ in TELEMETRY_STREAMS}


# -- counters -------------------------------------------------------------------------
@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(0, 15), max_size=60), st.booleans())
def test_vectorised_counter_check_equals_the_scalar_tracker(counters: list[int],
                                                             primed: bool) -> None:
    scalar, vector = CounterTracker(), CounterTracker()
    if primed:
        scalar.check(counters[0] if counters else 0)
        vector.check(counters[0] if counters else 0)
    expected = [scalar.check(c) for c in counters]
    codes, lost = check_counter_rows(vector, np.array(counters, dtype=np.int64))
    assert [(FRAME_CHECKS[int(k)], int(n)) for k, n in zip(codes, lost, strict=True)] == expected
    assert (vector.last, vector.candidate) == (scalar.last, scalar.candidate)


def test_vectorised_counter_check_accepts_a_long_in_order_run_in_one_step() -> None:
    tracker = CounterTracker()
    codes, lost = check_counter_rows(tracker, np.arange(1000) % 16)
    assert not codes.any() and not lost.any()
    assert tracker.last == 999 % 16


# -- a random telemetry stream with faults ------------------------------------------------
STATUS_ID = CODEC.frame_id("DriveStatus")


def telemetry_stream(rng: np.random.Generator, n_ms: int, start_us: int, status: bool = False,
                     faults: bool = True) -> list[tuple[int, bytes]]:
    """Frames as a drive sends them (1 ms force/position, 10 ms speed/current, 20 ms
    DriveStatus if ``status``), then losses, repeats, stale frames and bad CRCs."""
    frames: list[tuple[int, bytes]] = []
    counters = dict.fromkeys([*IDS, "DriveStatus"], 0)

    def emit(name: str, signals: dict[str, float]) -> None:
        frames.append((CODEC.frame_id(name), CODEC.encode(name, signals, counters[name])))
        counters[name] += 1

    for k in range(n_ms):
        t = start_us + 1000 * (k + 1)
        emit("TelemetryForce", {"DriveTime": t & 0xFFFFFFFF,
                                "Force": round(float(rng.normal(0, 300)), 1)})
        emit("TelemetryPosition", {"DriveTimeLow": t & 0xFFFFF,
                                   "Position1": float(rng.uniform(0, 359)),
                                   "Position2": float(rng.uniform(0, 359))})
        if k % 10 == 9:
            emit("TelemetrySpeed", {"DriveTimeLow": t & 0xFFFFF, "Speed1": 1290.25,
                                    "Speed2": float(rng.uniform(-8000, 8000))})
            emit("TelemetryCurrent", {"DriveTimeLow": t & 0xFFFFF, "Current1": -1.5,
                                      "Current2": float(rng.uniform(-30, 30))})
        if status and k % 20 == 19:
            emit("DriveStatus", {"State": 2, "Strategy": 1, "FaultBits": 0, "LastSequence": 3,
                                 "DriveTime": t & 0xFFFFFFFF})
    if not faults:
        return frames
    out: list[tuple[int, bytes]] = []
    for frame_id, data in frames:  # losses, repeats, stale frames, bad CRCs
        roll = rng.random()
        if roll < 0.03:
            continue
        if roll < 0.05 and out:
            out.append(out[-1])
        elif roll < 0.07 and len(out) > 8:
            out.append(out[-int(rng.integers(2, 8))])
        elif roll < 0.09:
            bad = bytearray(data)
            bad[int(rng.integers(0, 8))] ^= 1 << int(rng.integers(0, 8))
            out.append((frame_id, bytes(bad)))
            continue
        out.append((frame_id, data))
    return out


def scalar_reference(frames: list[tuple[int, bytes]], start: int | None,
                     ) -> tuple[Receiver, TelemetryStore, int | None]:
    """What the client did frame by frame before batching (cantools decode per frame)."""
    rx, store, now = Receiver(CODEC), TelemetryStore(5.0), start
    for frame_id, data in frames:
        frame = rx.receive(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        s = frame.signals
        if s is None:
            continue
        if frame.name == "DriveStatus":
            t = int(s["DriveTime"]) if now is None else extend_u32(int(s["DriveTime"]), now)
            now = t if now is None or t > now else now
            continue
        ring = getattr(store, RINGS[frame.name])
        if frame.name == "TelemetryForce":
            t = int(s["DriveTime"]) if now is None else extend_u32(int(s["DriveTime"]), now)
            ring.append(t, s["Force"])
            now = t if now is None or t > now else now
        elif now is not None:
            t = place_low_bits_scalar(int(s["DriveTimeLow"]), now)
            values = [v for k, v in s.items() if k not in ("CRC", "Counter", "DriveTimeLow")]
            ring.append(t, *values)
    return rx, store, now


def batched(frames: list[tuple[int, bytes]], start: int | None, cuts: list[int],
            ) -> tuple[Receiver, TelemetryStore, int | None]:
    rx, store, now = Receiver(CODEC), TelemetryStore(5.0), start
    batch = TelemetryBatch(CODEC, rx, store)

    def flush() -> int | None:
        latest, _ = batch.flush()
        return latest if now is None or (latest is not None and latest > now) else now

    for i, (frame_id, data) in enumerate(frames):
        if frame_id == STATUS_ID:  # what DriveClient does with a DriveStatus
            frame = rx.receive(can.Message(arbitration_id=frame_id, data=data,
                                           is_extended_id=False))
            if frame.signals is not None:
                raw = int(frame.signals["DriveTime"])
                if not batch.settled(now, raw):
                    now = flush()
                t = raw if now is None else extend_u32(raw, now)
                now = t if now is None or t > now else now
                batch.mark(t)
            continue
        assert batch.accepts(frame_id, len(data))
        batch.add(frame_id, data, now)
        if i in cuts:
            now = flush()
    now = flush()
    assert len(batch) == 0
    return rx, store, now


@pytest.mark.parametrize(("seed", "start", "status"), [
    (1, None, False), (2, 5_000_000, True), (3, 0xFFFFFFFF - 1500_000, True),
    (4, 1_048_000, False), (5, None, True)])
def test_batches_give_the_scalar_stats_values_and_drive_times(seed: int, start: int | None,
                                                              status: bool) -> None:
    rng = np.random.default_rng(seed)
    frames = telemetry_stream(rng, 3000, start if start is not None else 7_000, status)
    cuts = sorted(int(c) for c in rng.integers(0, len(frames), 25))
    rx_s, store_s, now_s = scalar_reference(frames, start)
    rx_b, store_b, now_b = batched(frames, start, cuts)
    assert rx_b.stats == rx_s.stats
    assert rx_s.stats.bad_crc > 0 and rx_s.stats.repeated > 0 and rx_s.stats.lost > 0
    assert now_b == now_s
    snap_s, snap_b = store_s.snapshot(), store_b.snapshot()
    for field in ("force", "positions", "speeds", "currents"):
        s_series, b_series = getattr(snap_s, field), getattr(snap_b, field)
        assert len(s_series.time_us) > 0
        for name in s_series.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(b_series, name), getattr(s_series, name),
                                          err_msg=f"{field}.{name}")


def test_a_far_jump_in_drive_time_takes_the_exact_sequential_path() -> None:
    rng = np.random.default_rng(9)
    frames = (telemetry_stream(rng, 50, 1_000_000, True)
              + telemetry_stream(rng, 50, 3_000_000_000, True))
    rx_s, store_s, now_s = scalar_reference(frames, None)
    rx_b, store_b, now_b = batched(frames, None, [])
    assert rx_b.stats == rx_s.stats and now_b == now_s
    np.testing.assert_array_equal(store_b.snapshot().positions.time_us,
                                  store_s.snapshot().positions.time_us)
    np.testing.assert_array_equal(store_b.snapshot().force.force_n,
                                  store_s.snapshot().force.force_n)


def test_only_standard_telemetry_frames_of_the_dbc_length_are_batched() -> None:
    batch = TelemetryBatch(CODEC, Receiver(CODEC), TelemetryStore(1.0))
    assert batch.accepts(IDS["TelemetryForce"], 8)
    assert not batch.accepts(IDS["TelemetryForce"], 7)
    assert not batch.accepts(CODEC.frame_id("DriveStatus"), 8)
    assert batch.flush() == (None, None)


def test_drive_status_of_a_sane_stream_needs_no_flush_so_batches_grow() -> None:
    rx, store = Receiver(CODEC), TelemetryStore(5.0)
    batch = TelemetryBatch(CODEC, rx, store)
    now: int | None = 2_000_000
    unsettled = 0
    for frame_id, data in telemetry_stream(np.random.default_rng(12), 400, 2_000_000, True,
                                           faults=False):
        if frame_id != STATUS_ID:
            batch.add(frame_id, data, now)
            continue
        raw = int(CODEC.decode(frame_id, data)["DriveTime"])
        unsettled += not batch.settled(now, raw)
        assert raw > (now or 0)  # the drive's time moves on: it is ahead of the base
        now = raw
        batch.mark(raw)
    assert unsettled == 0 and len(batch) > 800  # one batch of everything, never flushed
    count = len(batch)
    latest, arrival = batch.flush()
    assert latest == now and rx.stats.ok == count and arrival == 0.0


# -- vectorised encode: the 2-D path equals the per-signal path --------------------------
@pytest.mark.parametrize("name", ["TelemetryForce", "TelemetryPosition", "TelemetrySpeed",
                                  "TelemetryCurrent", "DriveStatus", "CommandStatus",
                                  "ForceCommand", "TimeGrant", "Heartbeat", "IdentityRequest"])
def test_encode_rows_matrix_path_equals_the_per_signal_path(name: str) -> None:
    rng = np.random.default_rng(hash(name) % 1000)
    fast, slow = Codec(), Codec()
    slow._matrix = {name: None}  # white box: force the per-signal path
    columns = {}
    for sig in fast.layout(name):
        if sig.name in ("CRC", "Counter"):
            continue
        lo = (-(1 << (sig.length - 1)) if sig.signed else 0) * sig.scale + sig.offset
        hi = ((1 << (sig.length - 1)) - 1 if sig.signed else (1 << sig.length) - 1) \
            * sig.scale + sig.offset
        if sig.integral:
            columns[sig.name] = rng.integers(int(lo), int(hi), 300, endpoint=True)
        else:
            columns[sig.name] = rng.uniform(lo, hi, 300)
    counters = rng.integers(0, 40, 300)
    np.testing.assert_array_equal(fast.encode_rows(name, columns, counters),
                                  slow.encode_rows(name, columns, counters))
    if columns:  # out of range: the same error from both paths
        key = next(iter(columns))
        bad = dict(columns, **{key: np.full(300, 1e12)})
        with pytest.raises(Exception) as fast_error:
            fast.encode_rows(name, bad, counters)
        with pytest.raises(Exception) as slow_error:
            slow.encode_rows(name, bad, counters)
        assert str(fast_error.value) == str(slow_error.value)
