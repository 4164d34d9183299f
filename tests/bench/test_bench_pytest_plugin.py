"""The ``actuator_bench`` pytest plugin, exercised by pytester on an ordinary acceptance test file.

(``pytester`` itself is enabled in tests/conftest.py, the root conftest, because
pytest only honours ``pytest_plugins`` there.) The inner runs are subprocesses: an
in-process run restores ``sys.modules`` afterwards, which drops numba modules that
numba has already registered, and the next compilation in this process fails.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

ACCEPTANCE_TESTS = '''
import pytest


def test_frequency_step_meets_the_spec(bench):
    run = bench.run("frequency_step")
    names = {m.name: m.outcome.value for m in run.measurements}
    assert names["frequency_error"] == "PASS", run
    assert names["settling_time"] == "PASS", run
    assert len(bench.recordings) == 1 and bench.recordings[0].stat().st_size > 0


def test_drive_client_is_ready(drive_client, bench_spec, bench_procedures):
    identity = drive_client.identity()
    assert identity.strategy.label == "cross-coupled"
    assert bench_procedures("minimum_force").name == "minimum_force"
    assert bench_spec.hash


def test_recorder_records_the_client(drive_client, bench_recorder):
    drive_client.advance_until(drive_client.drive_time_us + 100_000)
    bench_recorder.event("note", drive_time_us=drive_client.drive_time_us, text="hello")


@pytest.mark.hil
def test_needs_the_rig(drive_client):
    raise AssertionError("must not run without a real bus")
'''


def test_plugin_runs_acceptance_tests_on_the_virtual_actuator(
        pytester: pytest.Pytester) -> None:
    pytester.makepyfile(test_acceptance=ACCEPTANCE_TESTS)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-rs")
    result.assert_outcomes(passed=3, skipped=1)
    result.stdout.fnmatch_lines(["*hil test: no real CAN bus configured*"])


def test_hil_tests_are_not_skipped_when_a_bus_is_configured(
        pytester: pytest.Pytester) -> None:
    pytester.makepyfile(test_rig='''
import pytest

@pytest.mark.hil
def test_on_the_rig(bench_config):
    assert bench_config.real_bus
    assert bench_config.clock == "realtime"
    assert bench_config.bus.interface == "virtual"
''')
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "--bench-interface", "virtual",
                                "--bench-channel", "plugin-test-unused")
    result.assert_outcomes(passed=1)


def test_importing_the_plugin_loads_nothing_heavy() -> None:
    code = ("import sys, bench.pytest_plugin; "
            "heavy = [m for m in ('numpy', 'numba', 'can', 'matplotlib', 'scipy') "
            "if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == "[]"
