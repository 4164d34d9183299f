"""Error frames from the interface are counted and not fatal; unopenable buses: one line.

Error frames (python-can ``can.Message(is_error_frame=True)``, what an interface
delivers for bus errors) are injected on a virtual bus next to a working drive
during a lockstep procedure. Buses that cannot be opened are tried through the
real click groups (``bench run``, ``virtual-hw serve``) and ``drivers.bus.open_bus``.
"""

from __future__ import annotations

import socket
from pathlib import Path

import can
import pytest
from click.testing import CliRunner
from rel_support import InjectingRunner, rig, run_procedures

from bench.cli import cli as bench_cli
from bench.exit_codes import ExitCode
from bench.recording.inspection import summarize
from bench.recording.reader import Recording
from bench.recording.writer import Recorder
from bench.scored_recording import score_file
from drivers.bus import BusConfig, open_bus
from drivers.errors import BusOpenError
from procedures.registry import get_procedure
from procedures.results import Outcome
from procedures.spec import load_spec
from virtual_hw.cli import cli as vhw_cli
from virtual_hw.ideal_model import build_ideal_drive

ERROR_FRAMES = 25


def error_frame() -> can.Message:
    # what socketcan delivers for a bus error: CAN_ERR_FLAG with a class in the ID
    return can.Message(is_error_frame=True, arbitration_id=0x004, data=bytes(8),
                       is_extended_id=False)


def test_error_frames_are_counted_recorded_and_not_fatal(tmp_path: Path) -> None:
    path = tmp_path / "error_frames.mcap"
    injected = 0
    with rig(build_ideal_drive(), client_class=InjectingRunner) as r:
        client = r.client
        assert isinstance(client, InjectingRunner)

        def burst() -> None:
            nonlocal injected
            for _ in range(5):
                r.injector.send(error_frame())
                injected += 1

        # during the spin-up, the settle, and inside both measured spans of phase_step
        client.plan = [(t, burst) for t in (500_000, 2_000_000, 3_500_000, 4_200_000,
                                             4_800_000)]
        with Recorder(path) as recorder:
            client.add_listener(recorder)
            run_procedures(client, recorder, [get_procedure("phase_step")])
            client.remove_listener(recorder)
        assert injected == ERROR_FRAMES
        assert client.error_frames == ERROR_FRAMES
        assert client.stats.errors == 0  # not data: no E2E count is touched
    with Recording.open(path) as rec:
        assert rec.error_frame_count == ERROR_FRAMES
        assert rec.frame_stats["rx"].errors == 0
        assert any(f"error frames from the interface: {ERROR_FRAMES}" in line
                   for line in summarize(path))
    scored = score_file(path, load_spec())
    assert scored.reason == ""
    assert {m.outcome for p in scored.procedures for m in p.measurements} == {Outcome.PASS}


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize(("args", "words"), [
    (["--interface", "nope"], ["cannot open CAN bus", "expected an interface of python-can",
                               "socketcand", "but got 'nope'"]),
    (["--interface", "socketcan", "--channel", "vcan9"],
     ["cannot open CAN bus (interface socketcan, channel vcan9)"]),
], ids=["unknown-interface", "missing-socketcan-channel"])
def test_bench_run_on_a_bus_that_cannot_be_opened_says_what_was_tried(
        tmp_path: Path, args: list[str], words: list[str]) -> None:
    out = tmp_path / "logs"
    result = CliRunner().invoke(bench_cli, ["run", *args, "--out", str(out)])
    assert result.exit_code == ExitCode.ERROR, result.output
    lines = [li for li in result.output.splitlines() if li.strip()]
    errors = [li for li in lines if li.startswith("error:")]
    assert len(errors) == 1, result.output
    for word in words:
        assert word in errors[0], errors[0]
    assert "Traceback" not in result.output
    assert not out.exists() or not list(out.glob("*.mcap")), "nothing was run or recorded"


def test_virtual_hw_serve_on_an_unknown_interface_is_one_line() -> None:
    result = CliRunner().invoke(vhw_cli, ["serve", "--interface", "nope", "--model", "ideal"])
    assert result.exit_code == ExitCode.ERROR
    assert result.output.strip().startswith("error: cannot open CAN bus")
    assert "but got 'nope'" in result.output and len(result.output.strip().splitlines()) == 1


@pytest.mark.slow  # python-can's socketcand client retries the connection for 10 s
def test_socketcand_to_a_closed_port_names_host_and_port() -> None:
    port = closed_port()
    config = BusConfig(interface="socketcand", channel="vcan0",
                       kwargs={"host": "127.0.0.1", "port": port})
    with pytest.raises(BusOpenError) as info:
        open_bus(config)
    text = str(info.value)
    assert "\n" not in text
    assert "interface socketcand" in text and f"port={port}" in text and "127.0.0.1" in text
