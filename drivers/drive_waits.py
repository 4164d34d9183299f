"""How long the drive client waits for the drive, by clock (DESIGN.md, Time).

realtime: the wall clock is the drive's clock, so the client's timeouts are wall time
(what hardware needs: a drive that goes quiet is noticed within them).

lockstep: an outcome depends on drive time and on the drive's answers only. Telemetry
missing for more than the telemetry timeout is measured in drive time, at each answered
grant (:class:`TelemetryWatch`). An answer -- to a grant, a command, an identity
request -- costs no drive time, so only a drive that stopped or hung is late; the wall
clock bounds those waits by a backstop far above any answer time of a loaded machine
(:class:`Patience`), never by the short timeouts.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from drivers.drive_records import format_drive_time
from drivers.errors import TelemetryTimeout
from drivers.receive_side import WAIT_POLL_S

# Lockstep: wall time after which a drive that has not answered (a grant, a command, an
# identity request) is taken as stopped or hung. The virtual drive answers a 100 ms grant
# in about a millisecond of CPU; a machine loaded many times over still answers within a
# second, so 10 s is only ever reached by a drive that stopped.
LOCKSTEP_BACKSTOP_S = 10.0


class Patience:
    """Wall-clock bounds of the client's waits for an answer (not thread-safe: the client
    calls it with its condition held)."""

    def __init__(self, clock: str, backstop_s: float) -> None:
        self.lockstep = clock == "lockstep"
        self.backstop_s = backstop_s
        # the drive left the last wait unanswered past the backstop: the next waits use
        # their own timeouts (a disable on the way out of a broken run does not wait
        # another backstop); any answer makes the client patient again
        self.unanswered = False

    def bound(self, timeout_s: float) -> float:
        """Wall time to wait for an answer: ``timeout_s`` in realtime, at least the backstop
        in lockstep (unless the drive has just been found not answering)."""
        if not self.lockstep or self.unanswered:
            return timeout_s
        return max(timeout_s, self.backstop_s)

    def answered(self) -> None:
        self.unanswered = False

    def gave_up(self) -> None:
        self.unanswered = self.lockstep

    def wait(self, cond: threading.Condition, done: Callable[[], bool], timeout_s: float,
             check: Callable[[], None]) -> bool:
        """With ``cond`` held: wait until ``done()`` (True) or for ``timeout_s`` of wall
        time (False); ``check()`` (which may raise) runs between waits."""
        deadline = time.monotonic() + timeout_s
        while not done():
            check()
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.gave_up()
                return False
            cond.wait(min(remaining, WAIT_POLL_S))
        self.answered()
        return True


class TelemetryWatch:
    """Lockstep: TelemetryTimeout when no telemetry came for more than ``timeout_s`` of
    drive time (counted from the first known drive time until telemetry comes)."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self._timeout_us = round(timeout_s * 1e6)
        self.since_us: int | None = None  # drive time of the newest telemetry seen

    def check(self, now_us: int | None, newest_telemetry_us: int | None) -> None:
        """After an answered grant: ``now_us`` the drive time, ``newest_telemetry_us`` that
        of the newest valid telemetry sample (``None``: none yet)."""
        if now_us is None:
            return
        since = self.since_us
        if since is None or (newest_telemetry_us is not None and newest_telemetry_us > since):
            since = now_us if newest_telemetry_us is None else newest_telemetry_us
        self.since_us = since
        if now_us - since > self._timeout_us:
            raise TelemetryTimeout(
                f"no telemetry from the drive for {self.timeout_s:g} s of drive time (none "
                f"since drive time {format_drive_time(since)}; drive time now "
                f"{format_drive_time(now_us)})")


__all__ = ["LOCKSTEP_BACKSTOP_S", "Patience", "TelemetryWatch"]
