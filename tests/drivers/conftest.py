"""A small scripted drive for testing the DriveClient over a real python-can virtual bus.

:class:`ScriptedDrive` speaks the protocol with the project's own codec
(Transmitter/Receiver): it acknowledges commands, answers identity requests
and produces telemetry (an ideal sine force) either paced by the wall clock
(realtime) or on TimeGrant (lockstep). Tests use it where the full virtual
actuator would hide what is checked (refusals, silence, wrap-around, faults).
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import can
import pytest

from drivers.codec import Codec, Receiver, Transmitter
from drivers.drive_time import extend_u32
from drivers.protocol import CommandKind, CommandResult, ControlRequest, DriveState

U32 = 0xFFFFFFFF
LOW20 = (1 << 20) - 1
_channel_ids = itertools.count()

Decision = Callable[[str, Mapping[str, float]], CommandResult]


class ScriptedDrive:
    def __init__(
        self,
        channel: str,
        *,
        clock: str = "lockstep",
        start_us: int = 0,
        decide: Decision | None = None,
        answer_commands: bool = True,
        silent_after_us: int | None = None,
        telemetry_until_us: int | None = None,
        grant_delay_s: float = 0.0,
        fault_at_us: int | None = None,
        fault_bits: int = 0b1,
    ) -> None:
        self.codec = Codec()
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.tx = Transmitter(self.codec)
        self.rx = Receiver(self.codec)
        self.clock = clock
        self.time_us = start_us
        self.start_us = start_us
        self.decide = decide
        self.answer_commands = answer_commands
        self.silent_after_us = silent_after_us
        self.telemetry_until_us = telemetry_until_us  # no telemetry after it (status goes on)
        self.grant_delay_s = grant_delay_s  # wall time before each grant is worked off
        self.fault_at_us = fault_at_us
        self.fault_bits_on_fault = fault_bits
        self.state = DriveState.DISABLED
        self.strategy = 0
        self.fault_bits = 0
        self.last_sequence = 0
        self.amplitude_n = 0.0
        self.frequency_hz = 21.5
        self.phase_deg = 0.0
        self.received: list[tuple[str, dict[str, float]]] = []
        self._stop = threading.Event()
        self._wall_start = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="scripted-drive", daemon=True)

    # -- lifecycle -----------------------------------------------------------
    def start(self) -> ScriptedDrive:
        self._wall_start = time.monotonic()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.bus.shutdown()

    def names_received(self) -> list[str]:
        return [name for name, _ in self.received]

    # -- protocol ------------------------------------------------------------
    def send(self, name: str, signals: Mapping[str, float]) -> None:
        self.bus.send(self.tx.message(name, signals))

    def _silent(self, time_us: int) -> bool:
        return self.silent_after_us is not None and time_us > self.silent_after_us

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.002)
            if msg is not None:
                self._handle(msg)
            if self.clock == "realtime":
                elapsed = int((time.monotonic() - self._wall_start) * 1e6)
                self._advance_to(self.start_us + elapsed)

    def _handle(self, msg: can.Message) -> None:
        frame = self.rx.receive(msg)
        if frame.signals is None:
            return
        signals = dict(frame.signals)
        self.received.append((frame.name, signals))
        if frame.name == "TimeGrant" and self.clock == "lockstep":
            target = extend_u32(int(signals["GrantUntil"]), self.time_us)
            if self.grant_delay_s:  # a slow machine: the answer comes late in wall time
                self._stop.wait(self.grant_delay_s)
            self._advance_to(target)
            if not self._silent(self.time_us):
                self._status()
        elif frame.name in ("ForceCommand", "Control") and self.answer_commands:
            self._command(frame.name, signals)
        elif frame.name == "IdentityRequest":
            self.send("Identity", {"Page": 0, "FirmwareMajor": 2, "FirmwareMinor": 3,
                                   "FirmwarePatch": 4, "ProtocolMajor": 1, "ProtocolMinor": 0})
            self.send("Identity", {"Page": 1, "SerialNumber": 123456})
            self.send("Identity", {"Page": 2, "BuildHash": 0xDEADBEEF, "StrategyId": 1})

    def _command(self, name: str, signals: dict[str, float]) -> None:
        result = self.decide(name, signals) if self.decide else CommandResult.APPLIED
        sequence = int(signals["Sequence"])
        self.last_sequence = sequence
        if name == "ForceCommand":
            kind = CommandKind.FORCE
            if result == CommandResult.APPLIED:
                self.amplitude_n = signals["Amplitude"]
                self.frequency_hz = signals["Frequency"]
                self.phase_deg = signals["Phase"]
        else:
            kind = CommandKind.CONTROL
            request = int(signals["Request"])
            if result == CommandResult.APPLIED:
                if request == ControlRequest.ENABLE:
                    self.state = DriveState.RUNNING
                elif request == ControlRequest.DISABLE:
                    self.state = DriveState.DISABLED
                elif request == ControlRequest.CLEAR_FAULT:
                    self.state, self.fault_bits = DriveState.DISABLED, 0
                elif request == ControlRequest.SELECT_STRATEGY:
                    self.strategy = int(signals["Strategy"])
        self.send("CommandStatus", {"Sequence": sequence, "Kind": int(kind),
                                    "Result": int(result), "AppliedTime": self.time_us & U32})

    def force_at(self, time_us: int) -> float:
        omega = 2 * math.pi * self.frequency_hz
        return self.amplitude_n * math.cos(omega * time_us * 1e-6 + math.radians(self.phase_deg))

    def _status(self) -> None:
        self.send("DriveStatus", {"State": int(self.state), "Strategy": self.strategy,
                                  "FaultBits": self.fault_bits,
                                  "LastSequence": self.last_sequence,
                                  "DriveTime": self.time_us & U32})

    def _advance_to(self, target_us: int) -> None:
        first_ms = self.time_us // 1000 + 1
        for ms in range(first_ms, target_us // 1000 + 1):
            t = ms * 1000
            self.time_us = t
            if self.fault_at_us is not None and t >= self.fault_at_us \
                    and self.state != DriveState.FAULT and self.fault_bits == 0:
                self.state, self.fault_bits = DriveState.FAULT, self.fault_bits_on_fault
            if self._silent(t):
                continue
            if self.telemetry_until_us is not None and t > self.telemetry_until_us:
                if ms % 20 == 0:
                    self._status()
                continue
            force = max(-3276.8, min(3276.7, round(self.force_at(t), 1)))
            self.send("TelemetryForce", {"DriveTime": t & U32, "Force": force})
            self.send("TelemetryPosition", {"DriveTimeLow": t & LOW20,
                                            "Position1": (ms * 0.5) % 359.0,
                                            "Position2": (ms * 0.25) % 359.0})
            if ms % 10 == 0:
                self.send("TelemetrySpeed", {"DriveTimeLow": t & LOW20, "Speed1": 1290.0,
                                             "Speed2": -1290.0})
                self.send("TelemetryCurrent", {"DriveTimeLow": t & LOW20, "Current1": 1.5,
                                               "Current2": -1.5})
            if ms % 20 == 0:
                self._status()
        self.time_us = max(self.time_us, target_us)


@pytest.fixture
def virtual_channel() -> str:
    """A virtual-bus channel name of its own for each test."""
    return f"drivers-test-{next(_channel_ids)}"


@pytest.fixture
def client_bus(virtual_channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel=virtual_channel)
    yield bus
    bus.shutdown()


@pytest.fixture
def scripted_drive(virtual_channel: str) -> Iterator[Callable[..., ScriptedDrive]]:
    """Factory: ``scripted_drive(clock=..., ...)`` returns a started ScriptedDrive."""
    drives: list[ScriptedDrive] = []

    def make(**kwargs: Any) -> ScriptedDrive:
        drive = ScriptedDrive(virtual_channel, **kwargs).start()
        drives.append(drive)
        return drive

    yield make
    for drive in drives:
        drive.stop()
