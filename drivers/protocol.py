"""Named values of the protocol's enumerated signals.

These mirror the VAL_ tables of drivers/actuator.dbc (a test checks that they
agree), so code can say ``DriveState.RUNNING`` and a type checker sees it.
"""

from __future__ import annotations

import enum

PROTOCOL_VERSION = (1, 0)


class ControlRequest(enum.IntEnum):
    NONE = 0
    ENABLE = 1
    DISABLE = 2
    CLEAR_FAULT = 3
    SELECT_STRATEGY = 4


class Strategy(enum.IntEnum):
    PARALLEL = 0
    CROSS_COUPLED = 1

    @property
    def label(self) -> str:
        """CLI spelling: ``parallel`` or ``cross-coupled``."""
        return self.name.lower().replace("_", "-")

    @classmethod
    def from_label(cls, label: str) -> Strategy:
        for item in cls:
            if item.label == label or item.name.lower() == label.lower():
                return item
        valid = ", ".join(s.label for s in cls)
        raise ValueError(f"expected a strategy ({valid}), but got {label!r}")


class BenchState(enum.IntEnum):
    IDLE = 0
    RUNNING = 1
    ABORTING = 2


class CommandKind(enum.IntEnum):
    NONE = 0
    CONTROL = 1
    FORCE = 2


class CommandResult(enum.IntEnum):
    APPLIED = 0
    AMPLITUDE_OUT_OF_RANGE = 1
    FREQUENCY_OUT_OF_BAND = 2
    PHASE_OUT_OF_RANGE = 3
    UNKNOWN_STRATEGY = 4
    UNKNOWN_REQUEST = 5
    FAULTED = 6
    NOT_ALLOWED_IN_STATE = 7


class DriveState(enum.IntEnum):
    DISABLED = 0
    SPIN_UP = 1
    RUNNING = 2
    FAULT = 3
    STOPPING = 4


class FaultBit(enum.IntFlag):
    WATCHDOG = 1 << 0
    OVER_CURRENT = 1 << 1
    OVER_SPEED = 1 << 2
    ENCODER = 1 << 3
    POSITION_TRACKING = 1 << 4
    DC_LINK = 1 << 5
    INTERNAL = 1 << 6


def fault_names(bits: int) -> list[str]:
    """Names of the fault bits set in ``bits`` (unknown bits as ``bitN``)."""
    names = [f.name.lower() for f in FaultBit if bits & f.value and f.name]
    known = 0
    for f in FaultBit:
        known |= f.value
    names += [f"bit{i}" for i in range(8) if bits & ~known & (1 << i)]
    return names


# Working band and rated frequency of the actuator (paper Table 4).
RATED_FREQUENCY_HZ = 21.5
BAND_MIN_HZ = 19.0
BAND_MAX_HZ = 23.0
