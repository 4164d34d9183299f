"""The drive client's waiting rules (drivers/drive_waits.py): wall-clock bounds by clock,
lockstep telemetry loss in drive time."""

from __future__ import annotations

import threading

import pytest

from drivers.drive_waits import LOCKSTEP_BACKSTOP_S, Patience, TelemetryWatch
from drivers.errors import TelemetryTimeout
from drivers.telemetry_buffer import RingColumns, TelemetryStore


def test_realtime_waits_its_own_timeouts_and_lockstep_at_least_the_backstop() -> None:
    assert LOCKSTEP_BACKSTOP_S >= 10.0  # issue 14: a backstop for a hung process only
    assert Patience("realtime", 10.0).bound(0.2) == 0.2
    lockstep = Patience("lockstep", 10.0)
    assert lockstep.bound(0.2) == 10.0
    assert lockstep.bound(60.0) == 60.0  # a longer wait asked for is kept


def test_after_an_unanswered_wait_lockstep_is_impatient_until_the_drive_answers() -> None:
    patience = Patience("lockstep", 10.0)
    cond = threading.Condition()
    with cond:
        assert not patience.wait(cond, lambda: False, 0.0, lambda: None)
        assert patience.bound(1.0) == 1.0  # e.g. the disable on the way out of the run
        assert patience.wait(cond, lambda: True, 1.0, lambda: None)
    assert patience.bound(1.0) == 10.0


def test_a_wait_runs_the_check_between_waits_and_lets_its_error_through() -> None:
    patience = Patience("lockstep", 10.0)

    def check() -> None:
        raise ConnectionError("bus gone")

    with threading.Condition() as cond, pytest.raises(ConnectionError, match="bus gone"):
        patience.wait(cond, lambda: False, 5.0, check)


def test_telemetry_watch_counts_drive_time_from_the_newest_sample() -> None:
    watch = TelemetryWatch(0.5)
    watch.check(None, None)  # drive time not known yet: nothing to count
    watch.check(20_000, 20_000)
    watch.check(520_000, 20_000)  # exactly 0.5 s without: not more than the timeout
    watch.check(600_000, 599_000)  # telemetry again
    with pytest.raises(TelemetryTimeout) as info:
        watch.check(1_100_000, 599_000)
    assert str(info.value) == ("no telemetry from the drive for 0.5 s of drive time (none "
                               "since drive time 0.599000 s; drive time now 1.100000 s)")


def test_telemetry_watch_counts_from_the_first_drive_time_before_any_telemetry() -> None:
    watch = TelemetryWatch(0.2)
    watch.check(100_000, None)
    watch.check(300_000, None)
    with pytest.raises(TelemetryTimeout, match=r"none since drive time 0\.100000 s; drive "
                                               r"time now 0\.400000 s"):
        watch.check(400_000, None)


def test_newest_time_is_the_last_row_also_after_the_ring_wraps() -> None:
    ring = RingColumns(3, 1)
    assert ring.newest_time() is None
    for t in (1, 2, 3):
        ring.append(t, 0.0)
    assert ring.newest_time() == 3  # the last slot of the ring
    ring.extend([4, 5], [[0.0], [0.0]])
    assert ring.newest_time() == 5
    store = TelemetryStore(1.0)
    assert store.newest_time() is None
    store.force.append(7_000, 1.0)
    store.speeds.append(10_000, 1.0, 2.0)
    assert store.newest_time() == 10_000
