"""Exit codes of the ``bench`` command, for CI systems to act on."""

from __future__ import annotations

import enum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from procedures.results import Outcome


class ExitCode(enum.IntEnum):
    """Documented in README.md (Exit codes)."""

    PASS = 0  # every measurement passed (or the command succeeded)
    FAIL = 1  # at least one measurement failed / a regression was found
    USAGE = 2  # bad usage or bad input (options, config, spec, files); nothing was run
    ERROR = 3  # the run broke (bus, telemetry, drive fault, abort) or a result is inconclusive


def exit_code_for(outcome: Outcome) -> ExitCode:
    """The exit code of a run's or a recording's outcome: 0 pass, 1 fail, 3 error or
    inconclusive (a CI must not take an undecided result for a pass)."""
    return {"PASS": ExitCode.PASS, "FAIL": ExitCode.FAIL, "INCONCLUSIVE": ExitCode.ERROR,
            "ERROR": ExitCode.ERROR}[outcome.value]
