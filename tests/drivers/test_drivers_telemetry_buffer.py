"""The client's bounded telemetry rings."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.telemetry_buffer import RingColumns, TelemetryStore


def test_ring_keeps_the_newest_rows_in_arrival_order() -> None:
    ring = RingColumns(capacity=5, value_count=2)
    for i in range(8):
        ring.append(1000 * i, float(i), -float(i))
    time_us, values = ring.snapshot()
    np.testing.assert_array_equal(time_us, 1000 * np.arange(3, 8))
    np.testing.assert_array_equal(values[:, 0], np.arange(3, 8))
    np.testing.assert_array_equal(ring.last_values(2)[:, 1], [-6.0, -7.0])
    assert len(ring) == 5


def test_store_is_sized_by_history_and_estimates_amplitude() -> None:
    store = TelemetryStore(history_s=0.5)
    t = np.arange(1, 1001) * 1000  # 1 s of 1 kHz samples, more than the history
    force = 120.0 * np.cos(2 * np.pi * 20.0 * t * 1e-6)
    for ti, fi in zip(t, force, strict=True):
        store.force.append(int(ti), float(fi))
    snap = store.snapshot()
    assert snap.force.time_us.size == 500
    assert snap.force.time_us[0] == t[500]
    estimate = store.force_amplitude_estimate()
    assert estimate is not None and estimate == pytest.approx(120.0, rel=0.01)
    assert TelemetryStore(history_s=1.0).force_amplitude_estimate() is None
    with pytest.raises(ValueError, match="history_s > 0"):
        TelemetryStore(history_s=0)
