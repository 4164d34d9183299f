"""The drive client's heartbeat: python-can's public cyclic-task API, one send lock.

python-can buses are not thread-safe in general, so the heartbeat thread and the
commands must never be inside ``bus.send`` at once. The client owns that lock itself
(no private attribute of the bus, such as the one ``BusABC.send_periodic`` creates).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import can
from can.interfaces.virtual import VirtualBus

from drivers.client import DriveClient

DriveFactory = Callable[..., Any]  # tests/drivers/conftest.py ScriptedDrive factory


class OverlapCountingBus(VirtualBus):  # type: ignore[misc]
    """A virtual bus that counts calls of ``send`` that overlap another one."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel)
        self.overlaps = 0
        self.sends = 0
        self._inside = 0
        self._guard = threading.Lock()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with self._guard:
            self._inside += 1
            self.sends += 1
            if self._inside > 1:
                self.overlaps += 1
        try:
            time.sleep(0.001)  # widen the window in which a second sender would overlap
            super().send(msg, timeout)
        finally:
            with self._guard:
                self._inside -= 1


def test_heartbeat_and_commands_never_send_at_once(
        virtual_channel: str, scripted_drive: DriveFactory) -> None:
    drive = scripted_drive(clock="lockstep")
    bus = OverlapCountingBus(virtual_channel)
    try:
        with DriveClient(bus, clock="lockstep", heartbeat_period_s=0.002,
                         grant_step_us=10_000) as client:
            for amplitude in (100.0, 200.0, 300.0):
                client.set_force(amplitude, 21.5, 0.0)
                client.advance_until(client.drive_time_us + 100_000)
            heartbeats_before_close = sum(1 for n, _ in drive.received if n == "Heartbeat")
        sends_at_close = bus.sends
        time.sleep(0.02)
        sends_after_close = bus.sends
    finally:
        bus.shutdown()
    assert heartbeats_before_close >= 3
    assert bus.overlaps == 0
    assert sends_after_close == sends_at_close  # close() stopped the heartbeat
    assert drive.rx.stats.errors == 0 and drive.rx.stats.lost == 0
    # the client used its own lock, not the one BusABC.send_periodic adds to a bus
    assert not hasattr(bus, "_lock_send_periodic")
