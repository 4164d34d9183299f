"""Plausibility rules of received frames (drivers/plausibility.py), on synthetic streams."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.codec import Codec
from drivers.e2e import FRAME_CHECKS, USABLE_CODES, FrameCheck
from drivers.limits import CommandLimits
from drivers.plausibility import (
    Implausible,
    PlausibilityBounds,
    StreamChecker,
    StreamState,
    check_stream,
    stream_rules,
)

CODEC = Codec()
RULES = stream_rules(CODEC, position_steps=True)
FORCE_ID = CODEC.frame_id("TelemetryForce")
POSITION_ID = CODEC.frame_id("TelemetryPosition")
STATUS_ID = CODEC.frame_id("DriveStatus")
START_US = 5_000_000


def force_stream(n: int = 200, amplitude: float = 800.0) -> tuple[np.ndarray, np.ndarray,
                                                                    np.ndarray]:
    """Counters, drive times and forces of a nominal 1 kHz TelemetryForce stream."""
    k = np.arange(n)
    times = START_US + 1000 * k
    force = np.round(amplitude * np.cos(2 * math.pi * 21.5 * times / 1e6), 1)
    return k % 16, times, force[:, None]


def position_stream(n: int = 200) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    k = np.arange(n)
    times = START_US + 1000 * k
    angle = (360.0 * 21.5 * times / 1e6) % 360.0
    return k % 16, times % (1 << 20), np.column_stack([angle, (360.0 - angle) % 360.0])


def outcomes(checks: object) -> list[FrameCheck]:
    return [FRAME_CHECKS[int(c)] for c in checks.codes]  # type: ignore[attr-defined]


def test_position_steps_are_checked_only_when_asked() -> None:
    assert stream_rules(CODEC)[POSITION_ID].angles == ()
    assert RULES[POSITION_ID].angles == ("Position1", "Position2")


def test_rules_come_from_the_dbc_and_the_limits() -> None:
    assert set(RULES) == {CODEC.frame_id(name) for name in (
        "DriveStatus", "TelemetryForce", "TelemetryPosition", "TelemetrySpeed",
        "TelemetryCurrent")}
    assert RULES[FORCE_ID].cycle_us == 1000 and RULES[FORCE_ID].exact_cycles
    assert RULES[CODEC.frame_id("TelemetrySpeed")].cycle_us == 10_000
    assert not RULES[STATUS_ID].exact_cycles  # also sent at the end of lockstep grants
    bounds = PlausibilityBounds.from_limits(CommandLimits())
    # 4 m r w^2 at 1.25 x 23 Hz with m r = 0.02 kg m
    assert bounds.max_force_n == pytest.approx(0.08 * (2 * math.pi * 28.75) ** 2)
    assert dict(RULES[FORCE_ID].bounded)["Force"] == pytest.approx(bounds.max_force_n)
    smaller = PlausibilityBounds.from_limits(CommandLimits(eccentric_moment_kg_m=0.01))
    assert smaller.max_force_n == pytest.approx(bounds.max_force_n / 2)


def test_a_nominal_stream_is_plausible_throughout() -> None:
    for rule_id, (c, t, v) in ((FORCE_ID, force_stream()), (POSITION_ID, position_stream())):
        checks = check_stream(RULES[rule_id], StreamState(), c, t, v)
        assert all(check is FrameCheck.OK for check in outcomes(checks))


def _with(c: np.ndarray, t: np.ndarray, v: np.ndarray, at: int, counter: int, time: int,
          value: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The stream with one frame inserted before index ``at``."""
    return (np.insert(c, at, counter), np.insert(t, at, time),
            np.insert(v, at, value, axis=0))


@pytest.mark.parametrize(("time_delta_us", "value", "reason"), [
    (2_142_673_206 - START_US - 99_000, 100.0, Implausible.TIME_OFF_CYCLE),  # issue 12
    (2_142_673_000 - START_US - 99_000, 100.0, Implausible.TIME_NOT_COUNTED),
    (500, 100.0, Implausible.TIME_OFF_CYCLE),
    (-3000, 100.0, Implausible.TIME_NOT_ADVANCING),
    (1000, 2700.0, Implausible.FORCE_BEYOND_BOUND),
    (1000, -3276.8, Implausible.FORCE_BEYOND_BOUND),
    (1000, float("nan"), Implausible.FORCE_BEYOND_BOUND),
    (5000, 100.0, Implausible.TIME_NOT_COUNTED),  # 5 cycles on, counter says 1
])
def test_one_forged_force_frame_is_refused_and_costs_only_itself(
        time_delta_us: int, value: float, reason: Implausible) -> None:
    c, t, v = force_stream()
    at = 100  # inserted after frame 99, with the counter of frame 100 (passes the counter)
    c2, t2, v2 = _with(c, t, v, at, int(c[at]), int(t[at - 1]) + time_delta_us, value)
    checks = check_stream(RULES[FORCE_ID], StreamState(), c2, t2 % (1 << 32), v2)
    got = outcomes(checks)
    assert got[at] is FrameCheck.IMPLAUSIBLE and checks.reasons[at] == reason
    # the genuine frame with the same counter is not taken as repeated: nothing else refused
    assert [g for i, g in enumerate(got) if i != at] == [FrameCheck.OK] * (len(got) - 1)


def test_a_position_jump_faster_than_the_speed_bound_is_refused() -> None:
    c, t, v = position_stream()
    v[120, 0] = (v[119, 0] + 12.0) % 360.0  # 12 deg in 1 ms: 33 rev/s, above 28.75
    checks = check_stream(RULES[POSITION_ID], StreamState(), c, t, v)
    got = outcomes(checks)
    assert got[120] is FrameCheck.IMPLAUSIBLE
    assert checks.reasons[120] == Implausible.POSITION_STEP
    # the refused sample is missing from the stream, as a frame with a bad CRC would be
    assert got[121] is FrameCheck.LOST_BEFORE and checks.lost[121] == 1
    assert got.count(FrameCheck.OK) == len(got) - 2


@pytest.mark.parametrize(("hole", "expected"), [
    (5, [FrameCheck.LOST_BEFORE, FrameCheck.OK]),  # counted by the counter: 5 lost
    (16, [FrameCheck.IMPLAUSIBLE, FrameCheck.OK]),  # counter in step: time confirms later
    (25, [FrameCheck.OUT_OF_ORDER, FrameCheck.LOST_BEFORE]),  # counter resynchronises
])
def test_after_a_real_hole_the_stream_resynchronises(hole: int,
                                                     expected: list[FrameCheck]) -> None:
    c, t, v = force_stream(300)
    keep = np.ones(c.size, dtype=bool)
    keep[100:100 + hole] = False
    checks = check_stream(RULES[FORCE_ID], StreamState(), c[keep], t[keep], v[keep])
    got = outcomes(checks)
    assert got[100:102] == expected
    assert got[:100] == [FrameCheck.OK] * 100 and got[102:] == [FrameCheck.OK] * (len(got) - 102)


def test_drive_status_may_come_early_or_twice_but_not_late() -> None:
    rule = RULES[STATUS_ID]
    times = np.array([0, 20_000, 20_000, 35_000, 40_000, 100_000, 30_000]) + START_US
    counters = np.arange(times.size) % 16
    checks = check_stream(rule, StreamState(), counters, times, np.zeros((times.size, 0)))
    got = outcomes(checks)
    assert got[:5] == [FrameCheck.OK] * 5  # end-of-grant statuses: same time, early
    assert got[5] is FrameCheck.IMPLAUSIBLE  # 60 ms after the last with one counter step
    assert checks.reasons[5] == Implausible.TIME_NOT_COUNTED
    assert got[6] is FrameCheck.IMPLAUSIBLE  # before the last accepted time
    assert checks.reasons[6] == Implausible.TIME_NOT_ADVANCING


def _mess(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A force stream with random forgeries, repeats, reorders and holes."""
    rng = np.random.default_rng(seed)
    c, t, v = force_stream(600)
    rows = list(zip(c.tolist(), t.tolist(), v[:, 0].tolist(), strict=True))
    out: list[tuple[int, int, float]] = []
    i = 0
    while i < len(rows):
        r = rng.random()
        if r < 0.03:
            out.append((int(rng.integers(16)), int(rng.integers(1 << 32)),
                        float(rng.uniform(-3276.8, 3276.7))))
        elif r < 0.05 and out:
            out.append(out[-1])
        elif r < 0.06:
            i += int(rng.integers(1, 40))
            continue
        elif r < 0.07 and len(out) > 3:
            out.append(out[-3])
        out.append(rows[i])
        i += 1
    arr = np.array(out)
    return arr[:, 0].astype(np.int64), arr[:, 1].astype(np.int64), arr[:, 2:3]


@pytest.mark.parametrize("seed", range(8))
def test_the_vector_path_equals_the_frame_by_frame_checks(seed: int) -> None:
    c, t, v = _mess(seed)
    vector_state = StreamState()
    parts = [check_stream(RULES[FORCE_ID], vector_state, c[a:b], t[a:b], v[a:b])
             for a, b in ((0, 150), (150, 151), (151, c.size))]  # state kept across calls
    codes = np.concatenate([p.codes for p in parts])
    reasons = np.concatenate([p.reasons for p in parts])
    lost = np.concatenate([p.lost for p in parts])
    scalar = StreamChecker(RULES)
    one = [scalar.check(FORCE_ID, int(ci), {"DriveTime": int(ti), "Force": float(vi[0])})
           for ci, ti, vi in zip(c, t, v, strict=True)]
    assert [FRAME_CHECKS[int(k)] for k in codes] == [o[0] for o in one]
    assert lost.tolist() == [o[1] for o in one]
    assert reasons.tolist() == [-1 if o[2] is None else int(o[2]) for o in one]
    final = scalar.state(FORCE_ID)
    assert (vector_state.time, vector_state.values, vector_state.counters.last) == \
        (final.time, final.values, final.counters.last)
    # every forged frame that was accepted passed every rule: drive time in step
    accepted = t[np.isin(codes, USABLE_CODES)]
    assert np.all(np.diff(accepted) > 0)
