"""One signal of a DBC message as the codec sees it: bit position, scaling, range.

Also the names of the signals the protocol gives a meaning to (the E2E signals and the
drive-time fields); :mod:`drivers.codec` checks and uses them.
"""

from __future__ import annotations

from dataclasses import dataclass

CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "Counter"
E2E_SIGNALS = frozenset({CRC_SIGNAL, COUNTER_SIGNAL})
DRIVE_TIME_SIGNAL = "DriveTime"  # the drive's clock in us, modulo 2**length of the field
DRIVE_TIME_LOW_SIGNAL = "DriveTimeLow"  # its low bits only (placed by the receiver)


@dataclass(frozen=True)
class SignalLayout:
    """Bit position and scaling of one signal, read from the DBC."""

    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    unit: str

    @property
    def integral(self) -> bool:
        return self.scale == 1 and self.offset == 0

    @property
    def raw_range(self) -> tuple[int, int]:
        """The smallest and largest raw value the field holds."""
        if self.signed:
            return -(1 << (self.length - 1)), (1 << (self.length - 1)) - 1
        return 0, (1 << self.length) - 1

    @property
    def carried_range(self) -> tuple[float, float]:
        """The physical range the field's bits carry: its raw limits times scale plus offset."""
        lo, hi = self.raw_range
        return lo * self.scale + self.offset, hi * self.scale + self.offset
