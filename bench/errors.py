"""Errors raised by the bench package (CLI, campaign runner, recorder, reports)."""

from __future__ import annotations

from drivers.errors import ActuatorBenchError, BadInputError


class BenchError(ActuatorBenchError):
    """Root of every error raised by :mod:`bench`."""


class UsageError(BenchError, BadInputError, ValueError):
    """Bad options, configuration or input files given by the user."""


class RecordingError(BenchError, BadInputError, OSError):
    """A recording cannot be written or read (not MCAP, truncated, corrupt, ...)."""


class RunBroken(BenchError):
    """A run that had started could not go on (its recording or reports could not be
    written: a full disk, ...): exit 3, never "bad input" (something was run)."""
