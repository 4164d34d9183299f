"""The suite-wide guard of tests/conftest.py fails tests that leak threads or buses."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT_CONFTEST = Path(__file__).resolve().parents[1] / "conftest.py"

LEAKY_TESTS = '''
import threading
import can

KEPT = []

def test_leaks_a_notifier():
    bus = can.Bus(interface="virtual", channel="leak-a")
    can.Notifier(bus, [], timeout=0.05)  # never stopped, bus never shut down

def test_leaks_a_non_daemon_thread():
    stop = threading.Event()
    threading.Thread(target=stop.wait, args=(1.0,), name="forgotten").start()

def test_leaks_a_virtual_bus():
    KEPT.append(can.Bus(interface="virtual", channel="leak-b"))  # referenced, never shut down

def test_cleans_up():
    bus = can.Bus(interface="virtual", channel="leak-c")
    notifier = can.Notifier(bus, [], timeout=0.05)
    notifier.stop()
    bus.shutdown()
'''


def test_guard_reports_each_leak_and_passes_clean_tests(pytester: pytest.Pytester) -> None:
    conftest = ROOT_CONFTEST.read_text(encoding="utf-8")
    assert "LEAK_GRACE_S = 2.0" in conftest
    pytester.makeconftest(conftest.replace("LEAK_GRACE_S = 2.0", "LEAK_GRACE_S = 0.2"))
    pytester.makepyfile(test_leaky=LEAKY_TESTS)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-q")
    result.assert_outcomes(passed=4, errors=3)
    text = result.stdout.str()
    assert "threads still running: Notifier for bus" in text
    assert "threads still running: forgotten" in text
    assert "virtual buses not shut down: 'leak-b' x1" in text
