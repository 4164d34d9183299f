"""``virtual-hw serve``: in-process with CliRunner and as a subprocess over socketcand."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
import uuid

import can
from click.testing import CliRunner

from drivers.codec import Codec, Receiver, Transmitter
from virtual_hw.cli import cli

LISTEN_RE = re.compile(r"listening on socketcand://([\d.]+):(\d+)")


def test_serve_on_a_virtual_bus_for_a_duration() -> None:
    channel = f"cli-test-{uuid.uuid4().hex}"
    result = CliRunner().invoke(cli, ["serve", "--model", "ideal", "--interface", "virtual",
                                      "--channel", channel, "--duration", "0.3",
                                      "--clock", "lockstep"])
    assert result.exit_code == 0, result.output
    assert f"channel {channel}" in result.output
    assert "stopped at drive time 0.000 s" in result.output  # lockstep: no grants, no time


def test_serve_socketcand_for_a_duration() -> None:
    result = CliRunner().invoke(cli, ["serve", "--model", "ideal", "--socketcand",
                                      "127.0.0.1:0", "--duration", "0.2", "--clock", "realtime"])
    assert result.exit_code == 0, result.output
    assert LISTEN_RE.search(result.output)
    drive_s = float(re.search(r"drive time ([\d.]+) s", result.output).group(1))  # type: ignore[union-attr]
    assert 0.05 <= drive_s <= 2.0


def test_bad_override_is_a_one_line_usage_error() -> None:
    result = CliRunner().invoke(cli, ["serve", "--model", "ideal", "--set", "nonsense",
                                      "--duration", "0"])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: override: expected")


def test_socketcand_and_interface_together_is_refused() -> None:
    result = CliRunner().invoke(cli, ["serve", "--model", "ideal", "--socketcand", "127.0.0.1:0",
                                      "--interface", "virtual", "--duration", "0"])
    assert result.exit_code == 2
    assert "either --socketcand or --interface" in result.output


def test_subprocess_serves_across_processes_and_stops_on_sigterm() -> None:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "virtual_hw.cli", "serve", "--model", "ideal",
         "--socketcand", "127.0.0.1:0", "--duration", "30"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        match = LISTEN_RE.search(line)
        assert match, line
        codec = Codec()
        tx, rx = Transmitter(codec), Receiver(codec)
        bus = can.Bus(interface="socketcand", host=match.group(1), port=int(match.group(2)),
                      channel="vcan0")
        try:
            bus.send(tx.message("IdentityRequest"))
            pages: set[int] = set()
            deadline = time.monotonic() + 10.0
            while len(pages) < 3 and time.monotonic() < deadline:
                msg = bus.recv(0.2)
                if msg is not None:
                    frame = rx.receive(msg)
                    if frame.name == "Identity" and frame.signals is not None:
                        pages.add(int(frame.signals["Page"]))
            assert pages == {0, 1, 2}
        finally:
            bus.shutdown()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        assert "stopped at drive time" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
