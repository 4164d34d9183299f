"""Errors raised by the procedures package (spec, procedures, scoring)."""

from __future__ import annotations


class ProcedureError(Exception):
    """Root of every error raised by :mod:`procedures`."""


class SpecError(ProcedureError, ValueError):
    """The spec file is malformed; the message names the key and what was expected."""
