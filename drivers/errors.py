"""Errors raised by the drivers package.

One root, :class:`DriverError`; each subclass also inherits the builtin it
resembles so callers that only know the builtins still catch it.
"""

from __future__ import annotations


class DriverError(Exception):
    """Root of every error raised by :mod:`drivers`."""


class ProtocolError(DriverError, ValueError):
    """A frame or a signal value does not fit the protocol (drivers/actuator.dbc)."""


class CommandInvalid(DriverError, ValueError):
    """The bench refused to send a command because it is out of range."""


class CommandRejected(DriverError):
    """The drive refused a command; ``reason`` is the drive's Result code name."""

    def __init__(self, message: str, *, reason: str = "", code: int = 0) -> None:
        super().__init__(message)
        self.reason = reason
        self.code = code


class TelemetryTimeout(DriverError, TimeoutError):
    """Expected telemetry or an acknowledgement did not arrive in time."""


class DriveFault(DriverError):
    """The drive reported a fault (``fault_bits`` holds the DriveStatus FaultBits)."""

    def __init__(self, message: str, *, fault_bits: int = 0) -> None:
        super().__init__(message)
        self.fault_bits = fault_bits


class BusOpenError(DriverError, OSError):
    """A CAN bus could not be opened with the given configuration."""


class ConfigError(DriverError, ValueError):
    """A station file or bus option is malformed."""


class BusError(DriverError, OSError):
    """An open CAN bus failed while in use (send or receive raised)."""
