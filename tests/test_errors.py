"""The project's errors: one root, bad input marked as such, facts as attributes."""

from __future__ import annotations

import pickle

import pytest

from bench.errors import BenchError, RecordingError, UsageError
from drivers.cli_errors import ExitCode, exit_code_of_error
from drivers.errors import (
    ActuatorBenchError,
    BadInputError,
    CommandInvalid,
    ConfigError,
    DriveFault,
    DriverError,
    ProtocolError,
    TelemetryTimeout,
)
from drivers.limits import CommandLimits
from procedures.errors import ProcedureError, ProtocolVersionError, SignalAnalysisError, SpecError
from virtual_hw.errors import ParameterError, VirtualHwError


@pytest.mark.parametrize("root", [BenchError, DriverError, ProcedureError, VirtualHwError])
def test_every_package_root_inherits_the_project_root(root: type[Exception]) -> None:
    assert issubclass(root, ActuatorBenchError)
    assert not issubclass(root, BadInputError)  # a package's root alone is not bad input


@pytest.mark.parametrize(("error", "builtin", "code"), [
    (UsageError("x"), ValueError, ExitCode.USAGE),
    (RecordingError("x"), OSError, ExitCode.USAGE),
    (ConfigError("x"), ValueError, ExitCode.USAGE),
    (ProtocolError("x"), ValueError, ExitCode.USAGE),
    (ProtocolVersionError("x"), ValueError, ExitCode.USAGE),
    (SpecError("x"), ValueError, ExitCode.USAGE),
    (ParameterError("x"), ValueError, ExitCode.USAGE),
    (CommandInvalid("phase", 400.0, "0..<360 deg"), ValueError, ExitCode.USAGE),
    (TelemetryTimeout("x"), TimeoutError, ExitCode.ERROR),
    (DriveFault("x"), DriverError, ExitCode.ERROR),
    (SignalAnalysisError("x"), ValueError, ExitCode.ERROR),
])
def test_errors_keep_their_builtin_and_map_to_one_exit_code(
        error: ActuatorBenchError, builtin: type[Exception], code: ExitCode) -> None:
    assert isinstance(error, builtin)
    assert exit_code_of_error(error) == code


def test_command_invalid_carries_quantity_value_and_limit() -> None:
    with pytest.raises(CommandInvalid) as info:
        CommandLimits().check(100.0, 25.0, 0.0)
    exc = info.value
    assert (exc.quantity, exc.value) == ("frequency", 25.0)
    assert exc.limit == "19..23 Hz (working band)"
    assert str(exc) == "frequency: expected 19..23 Hz (working band), but got 25 Hz"
    with pytest.raises(CommandInvalid) as info:
        CommandLimits().check(5000.0, 21.5, 0.0)
    assert (info.value.quantity, info.value.value) == ("amplitude", 5000.0)
    assert info.value.limit.startswith("0..") and info.value.given == "5000 N"


def test_command_invalid_survives_pickling_with_its_attributes() -> None:
    exc = CommandInvalid("amplitude", 5000.0, "0..730.0 N", given="5000 N")
    copy = pickle.loads(pickle.dumps(exc))
    assert (copy.quantity, copy.value, copy.limit, copy.given, str(copy)) == (
        exc.quantity, exc.value, exc.limit, exc.given, str(exc))
