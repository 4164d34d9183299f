"""The ``bench`` command line: a thin click group over the library.

Sub-commands live in :mod:`bench.commands`, one module each, loaded lazily so
``bench --help`` stays instant. Errors of the project's packages become one
line on stderr and an exit code (:class:`bench.exit_codes.ExitCode`); use
``--debug`` for the traceback.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
from typing import Any

import click

from bench import __version__
from bench.exit_codes import ExitCode
from bench.safe_text import printable, without_traceback

_COMMANDS_PACKAGE = "bench.commands"


def project_errors() -> tuple[type[BaseException], ...]:
    """The error roots of the project's packages."""
    from bench.errors import BenchError
    from drivers.errors import DriverError
    from procedures.errors import ProcedureError
    from virtual_hw.errors import VirtualHwError

    return (BenchError, DriverError, ProcedureError, VirtualHwError)


def usage_errors() -> tuple[type[BaseException], ...]:
    """Errors that mean the input was bad (exit code USAGE rather than ERROR)."""
    from bench.errors import RecordingError, UsageError
    from drivers.errors import CommandInvalid, ConfigError, ProtocolError
    from procedures.errors import SpecError
    from virtual_hw.errors import ParameterError

    return (UsageError, RecordingError, CommandInvalid, ConfigError, ProtocolError, SpecError,
            ParameterError)


class ErrorReportingGroup(click.Group):
    """A click group that turns the project's errors into one line and an exit code.

    Bad input (:func:`usage_errors`) exits with USAGE, other project errors with
    ERROR; ``OSError`` exits with ``os_error_code``. ``--debug`` re-raises instead.
    """

    os_error_code = ExitCode.USAGE  # for bench: mostly files named on the command line

    def invoke(self, ctx: click.Context) -> Any:
        debug = bool(ctx.params.get("debug"))
        try:
            return super().invoke(ctx)
        except project_errors() as exc:
            if debug:
                raise
            code = ExitCode.USAGE if isinstance(exc, usage_errors()) else ExitCode.ERROR
            click.echo(f"error: {printable(without_traceback(str(exc)))}", err=True)
            ctx.exit(int(code))
        except OSError as exc:
            if debug:
                raise
            click.echo(f"error: {printable(without_traceback(str(exc)))}", err=True)
            ctx.exit(int(self.os_error_code))


class LazyGroup(ErrorReportingGroup):
    """A click group whose sub-commands are the modules of :mod:`bench.commands`."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        package = importlib.import_module(_COMMANDS_PACKAGE)
        names = [m.name.replace("_", "-") for m in pkgutil.iter_modules(package.__path__)
                 if not m.name.startswith("_")]
        return sorted(names)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        module_name = f"{_COMMANDS_PACKAGE}.{cmd_name.replace('-', '_')}"
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:
                return None
            raise
        command = getattr(module, "command", None)
        return command if isinstance(command, click.Command) else None


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="bench")
@click.option("--debug", is_flag=True, help="Show full tracebacks instead of one-line errors.")
@click.pass_context
def cli(ctx: click.Context, debug: bool) -> None:
    """HIL test bench for the drive firmware of an electric vibration-damping actuator.

    Runs the Table 4 acceptance procedures (Hao et al., IEEE Access 2020) over CAN
    against real hardware or the virtual actuator, records every frame to MCAP
    under logs/, scores recordings against the spec and writes reports.

    Exit codes: 0 pass, 1 fail (or regression), 2 bad usage or input,
    3 run error or inconclusive result.
    """
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    cli.main(args=argv if argv is not None else sys.argv[1:], prog_name="bench")
