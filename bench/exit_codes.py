"""Exit codes of the ``bench`` command, for CI systems to act on.

:class:`ExitCode` itself lives in :mod:`drivers.cli_errors`, shared with ``virtual-hw``.
"""

from __future__ import annotations

from drivers.cli_errors import ExitCode
from procedures.results import Outcome


def exit_code_for(outcome: Outcome) -> ExitCode:
    """The exit code of a run's or a recording's outcome: 0 pass, 1 fail, 3 error or
    inconclusive (a CI must not take an undecided result for a pass)."""
    return {"PASS": ExitCode.PASS, "FAIL": ExitCode.FAIL, "INCONCLUSIVE": ExitCode.ERROR,
            "ERROR": ExitCode.ERROR}[outcome.value]


__all__ = ["ExitCode", "exit_code_for"]
