"""Errors raised by the virtual actuator."""

from __future__ import annotations

from drivers.errors import ActuatorBenchError, BadInputError


class VirtualHwError(ActuatorBenchError):
    """Root of every error raised by :mod:`virtual_hw`."""


class ParameterError(VirtualHwError, BadInputError, ValueError):
    """A parameter file or override is malformed or out of range."""


class SupervisorTimeError(VirtualHwError, ValueError):
    """A drive time given to the supervisor lies before the time it has reached."""
