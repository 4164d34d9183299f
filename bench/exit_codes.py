"""Exit codes of the ``bench`` command, for CI systems to act on."""

from __future__ import annotations

import enum


class ExitCode(enum.IntEnum):
    """Documented in README.md (Exit codes)."""

    PASS = 0  # every measurement passed (or the command succeeded)
    FAIL = 1  # at least one measurement failed / a regression was found
    USAGE = 2  # bad usage or bad input (options, config, spec, files); nothing was run
    ERROR = 3  # the run broke (bus, telemetry, drive fault, abort) or a result is inconclusive
