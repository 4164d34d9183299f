"""Errors raised by the procedures package (spec, procedures, scoring)."""

from __future__ import annotations

from drivers.errors import ActuatorBenchError, BadInputError, ProtocolError


class ProcedureError(ActuatorBenchError):
    """Root of every error raised by :mod:`procedures`."""


class SpecError(ProcedureError, BadInputError, ValueError):
    """The spec file is malformed; the message names the key and what was expected."""


class SignalAnalysisError(ProcedureError, ValueError):
    """A signal-analysis function was called with bad arguments (a caller's mistake).

    Data problems (gaps, too few samples, non-finite values) are not raised: the
    estimators return ``Estimate(ok=False, reason=...)`` instead.
    """


class ProtocolVersionError(ProcedureError, ProtocolError):
    """A recording speaks another major protocol version than the scorer implements.

    Also a :class:`drivers.errors.ProtocolError` (and so a ValueError): bad input.
    """
