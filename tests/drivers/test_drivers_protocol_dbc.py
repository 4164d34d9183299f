"""The DBC itself, the codec round trip over every signal range, enums and the CRC."""

from __future__ import annotations

import enum
import logging
import re
import subprocess
import sys
import warnings
from typing import Any

import cantools
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import protocol
from drivers.codec import COUNTER_SIGNAL, CRC_SIGNAL, Codec, dbc_path
from drivers.e2e import CRC8_INIT, CRC8_POLY, CRC8_XOR_OUT, crc8, crc8_rows

CODEC = Codec()
MESSAGE_NAMES = CODEC.message_names


def reference_crc8(data: bytes, poly: int = 0x1D, init: int = 0xFF, xor_out: int = 0xFF) -> int:
    """Bit-by-bit CRC-8 (MSB first, no reflection), written from the definition."""
    crc = init
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ xor_out


def raw_range(sig: Any) -> tuple[int, int]:
    """Raw integer range allowed by the signal's DBC min/max and bit width."""
    lo_bits = -(1 << (sig.length - 1)) if sig.is_signed else 0
    hi_bits = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    lo = lo_bits if sig.minimum is None else int(np.ceil((sig.minimum - sig.offset) / sig.scale
                                                         - 1e-9))
    hi = hi_bits if sig.maximum is None else int(np.floor((sig.maximum - sig.offset) / sig.scale
                                                          + 1e-9))
    return max(lo, lo_bits), min(hi, hi_bits)


def payload_signals(message: Any, page: int | None) -> list[Any]:
    chosen = []
    for sig in message.signals:
        if sig.name in (CRC_SIGNAL, COUNTER_SIGNAL) or sig.is_multiplexer:
            continue
        if sig.multiplexer_ids and page not in sig.multiplexer_ids:
            continue
        chosen.append(sig)
    return chosen


@pytest.mark.parametrize("name", MESSAGE_NAMES)
@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_every_message_round_trips_scalar_and_vectorised(name: str, data: st.DataObject) -> None:
    message = CODEC.message(name)
    mux = [s for s in message.signals if s.is_multiplexer]
    page = None
    values: dict[str, float] = {}
    if mux:
        pages = sorted({i for s in message.signals for i in (s.multiplexer_ids or [])})
        page = data.draw(st.sampled_from(pages), label="page")
        values[mux[0].name] = page
    raws: dict[str, int] = {}
    for sig in payload_signals(message, page):
        lo, hi = raw_range(sig)
        raws[sig.name] = data.draw(st.integers(lo, hi), label=sig.name)
        values[sig.name] = raws[sig.name] * sig.scale + sig.offset
    counter = data.draw(st.integers(0, 15), label="counter")

    encoded = CODEC.encode(name, values, counter)
    assert len(encoded) == message.length
    assert CODEC.check(message.frame_id, encoded).usable
    decoded = CODEC.decode(message.frame_id, encoded)
    assert decoded[COUNTER_SIGNAL] == counter
    for sig_name, value in values.items():
        sig = message.get_signal_by_name(sig_name)
        assert decoded[sig_name] == pytest.approx(value, abs=sig.scale * 1e-6), sig_name

    columns = {s.name: np.array([values.get(s.name, 0)]) for s in message.signals
               if s.name not in (CRC_SIGNAL, COUNTER_SIGNAL)}
    rows = CODEC.encode_rows(name, columns, np.array([counter]))
    assert bytes(rows[0]) == encoded
    back, crc_ok = CODEC.decode_rows(name, rows)
    assert bool(crc_ok[0])
    for sig_name, value in values.items():
        sig = message.get_signal_by_name(sig_name)
        assert float(back[sig_name][0]) == pytest.approx(value, abs=sig.scale * 1e-6), sig_name


def _upper_snake(label: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", label).upper()


ENUM_TABLES: list[tuple[str, str, type[enum.IntEnum], dict[str, str]]] = [
    ("Control", "Request", protocol.ControlRequest, {}),
    ("Control", "Strategy", protocol.Strategy, {}),
    ("Heartbeat", "BenchState", protocol.BenchState, {}),
    # the DBC spells the message name, the enum says what it is
    ("CommandStatus", "Kind", protocol.CommandKind, {"FORCE_COMMAND": "FORCE"}),
    ("CommandStatus", "Result", protocol.CommandResult, {}),
    ("DriveStatus", "State", protocol.DriveState, {}),
    ("DriveStatus", "Strategy", protocol.Strategy, {}),
    ("Identity", "StrategyId", protocol.Strategy, {}),
]


@pytest.mark.parametrize(("message", "signal", "enum_type", "aliases"), ENUM_TABLES)
def test_protocol_enums_agree_with_the_dbc_value_tables(
        message: str, signal: str, enum_type: type[enum.IntEnum], aliases: dict[str, str]) -> None:
    choices = CODEC.message(message).get_signal_by_name(signal).choices
    from_dbc = {int(value): aliases.get(_upper_snake(str(label)), _upper_snake(str(label)))
                for value, label in choices.items()}
    from_enum = {int(member): member.name for member in enum_type}
    assert from_dbc == from_enum


def test_fault_bits_match_the_dbc_comment() -> None:
    comment = CODEC.message("DriveStatus").get_signal_by_name("FaultBits").comment
    for member in protocol.FaultBit:
        bit = int(member).bit_length() - 1
        assert f"bit {bit} " in comment, member
    assert protocol.fault_names(0b1000_0011) == ["watchdog", "over_current", "bit7"]


def test_crc8_sae_j1850_check_value_and_data_id_coverage() -> None:
    assert (CRC8_POLY, CRC8_INIT, CRC8_XOR_OUT) == (0x1D, 0xFF, 0xFF)
    assert reference_crc8(b"123456789") == 0x4B  # catalogue check value of CRC-8/SAE-J1850
    # crc8() covers the data ID (two bytes, little-endian) then the payload: "12" + "3456789"
    assert crc8(0x3231, b"3456789") == 0x4B


@settings(max_examples=100, deadline=None)
@given(frame_id=st.integers(0, 0x7FF), payload=st.binary(min_size=0, max_size=7))
def test_crc8_scalar_and_rows_agree_with_the_reference(frame_id: int, payload: bytes) -> None:
    expected = reference_crc8(bytes([frame_id & 0xFF, frame_id >> 8]) + payload)
    assert crc8(frame_id, payload) == expected
    row = np.frombuffer(bytes([0]) + payload, dtype=np.uint8).reshape(1, -1)
    assert int(crc8_rows(frame_id, row)[0]) == expected


def test_dbc_loads_in_cantools_without_warnings(caplog: pytest.LogCaptureFixture) -> None:
    with warnings.catch_warnings(record=True) as caught, caplog.at_level(logging.WARNING):
        warnings.simplefilter("always")
        db = cantools.database.load_file(str(dbc_path()), strict=True)
    assert [str(w.message) for w in caught] == []
    assert [r.getMessage() for r in caplog.records if r.name.startswith("cantools")] == []
    assert len(db.messages) == 12


def test_cantools_dump_lists_every_message() -> None:
    result = subprocess.run([sys.executable, "-m", "cantools", "dump", str(dbc_path())],
                            capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 0, result.stderr
    listed = re.findall(r"^\s*Name:\s+(\S+)\s*$", result.stdout, flags=re.MULTILINE)
    assert listed == [m.name for m in CODEC.database.messages]


def test_signals_are_documented_and_resolve_the_spec() -> None:
    for message in CODEC.database.messages:
        assert message.comment, message.name
        for sig in message.signals:
            assert sig.comment, f"{message.name}.{sig.name}"
            assert sig.minimum is not None and sig.maximum is not None, sig.name
    scale = {(m, s): CODEC.message(m).get_signal_by_name(s).scale for m, s in [
        ("TelemetryForce", "Force"), ("ForceCommand", "Amplitude"),
        ("ForceCommand", "Frequency"), ("ForceCommand", "Phase"),
        ("TelemetryPosition", "Position1")]}
    assert scale[("TelemetryForce", "Force")] <= 0.1  # issue 2: force to 0.1 N
    assert scale[("ForceCommand", "Amplitude")] <= 0.1
    assert scale[("ForceCommand", "Frequency")] <= 0.001  # 0.001 Hz
    assert scale[("ForceCommand", "Phase")] <= 0.01  # 0.01 deg
    assert scale[("TelemetryPosition", "Position1")] <= 360 / 2**14  # 14-bit encoder
