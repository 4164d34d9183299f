"""Errors raised by the drivers package, and the project's root error.

:class:`ActuatorBenchError` is the root of every error the project raises; it lives
here because drivers/ is the package every other one imports. Each package has one
root that inherits it (:class:`DriverError` here; ``bench.errors.BenchError``,
``procedures.errors.ProcedureError``, ``virtual_hw.errors.VirtualHwError``), and each
error also inherits the builtin it resembles so callers that only know the builtins
still catch it. Errors that mean "the input was bad" also inherit
:class:`BadInputError`, which the command lines turn into exit code 2
(:mod:`drivers.cli_errors`).
"""

from __future__ import annotations


class ActuatorBenchError(Exception):
    """Root of every error raised by the project's packages."""


class BadInputError(ActuatorBenchError):
    """The input was bad (options, station/spec/parameter files, recordings, commands
    out of range): a command line exits with USAGE rather than ERROR."""


class DriverError(ActuatorBenchError):
    """Root of every error raised by :mod:`drivers`."""


class ProtocolError(DriverError, BadInputError, ValueError):
    """A frame or a signal value does not fit the protocol (drivers/actuator.dbc)."""


class CommandInvalid(DriverError, BadInputError, ValueError):
    """The bench refused to send a command because it is out of range.

    ``quantity`` names what is out of range ("amplitude", "frequency", "phase",
    "strategy", a client option), ``value`` is the value given and ``limit`` the
    expected range as text ("19..23 Hz (working band)"); the message is
    ``"<quantity>: expected <limit>, but got <given>"``, ``given`` being how the value
    is shown (default ``str(value)``).
    """

    def __init__(self, quantity: str, value: object, limit: str, *,
                 given: str | None = None) -> None:
        self.quantity = quantity
        self.value = value
        self.limit = limit
        self.given = str(value) if given is None else given
        super().__init__(f"{quantity}: expected {limit}, but got {self.given}")

    def __reduce__(self) -> tuple[object, ...]:  # keep the attributes through pickling
        return (_rebuild_command_invalid, (self.quantity, self.value, self.limit, self.given))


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


class ConfigError(DriverError, BadInputError, ValueError):
    """A station file or bus option is malformed."""


class BusError(DriverError, OSError):
    """An open CAN bus failed while in use (send or receive raised)."""


def _rebuild_command_invalid(quantity: str, value: object, limit: str,
                             given: str) -> CommandInvalid:
    return CommandInvalid(quantity, value, limit, given=given)
