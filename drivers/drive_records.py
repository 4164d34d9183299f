"""Frozen records the drive client hands out: acknowledgement, status, identity."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

from drivers.drive_time import US_PER_S
from drivers.protocol import CommandKind, CommandResult, DriveState, Strategy, fault_names

E = TypeVar("E", bound=int)


def enum_or_int(kind: type[E], value: float) -> E | int:
    try:
        return kind(int(value))
    except ValueError:
        return int(value)


@dataclass(frozen=True)
class Ack:
    """The drive's acknowledgement (CommandStatus) of one command."""

    sequence: int
    kind: CommandKind | int
    result: CommandResult | int
    applied_time_us: int  # full (unwrapped) drive time at which it took effect / was refused

    @property
    def applied(self) -> bool:
        return self.result == CommandResult.APPLIED

    @property
    def result_name(self) -> str:
        return self.result.name if isinstance(self.result, CommandResult) else str(self.result)


@dataclass(frozen=True)
class DriveStatusValues:
    """The latest DriveStatus frame."""

    state: DriveState | int
    strategy: Strategy | int
    fault_bits: int
    last_sequence: int
    drive_time_us: int

    @property
    def fault_names(self) -> list[str]:
        return fault_names(self.fault_bits)


@dataclass(frozen=True)
class Identity:
    """Who the drive is, from the three Identity pages."""

    firmware_version: tuple[int, int, int]
    protocol_version: tuple[int, int]
    serial_number: int
    build_hash: int
    strategy: Strategy | int

    @property
    def version_string(self) -> str:
        """Same spelling as virtual_hw.interface.DriveIdentity.version_string."""
        major, minor, patch = self.firmware_version
        label = self.strategy.label if isinstance(self.strategy, Strategy) else str(self.strategy)
        return f"{major}.{minor}.{patch}+{label}.{self.build_hash:08x}"


def format_drive_time(time_us: int | None) -> str:
    return "none yet" if time_us is None else f"{time_us / US_PER_S:.6f} s"
