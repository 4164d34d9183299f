"""The fast scalar codec (drivers/scalar_codec.py) against cantools, over every message.

Codec.encode / Codec.decode take the fast path; Codec._encode_cantools /
Codec._decode_cantools are the cantools reference. Values are drawn across and
beyond each signal's range (fractions, exact limits, just outside, NaN/inf, other
numeric types): the two paths must give the same bytes, or both refuse the value
with the same ProtocolError text.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.codec import COUNTER_SIGNAL, CRC_SIGNAL, Codec
from drivers.e2e import crc8, crc8_id_state, crc8_payload
from drivers.errors import ProtocolError
from drivers.scalar_codec import ScalarMessageCodec

CODEC = Codec()
PLAIN = tuple(n for n in CODEC.message_names if not CODEC.message(n).is_multiplexed())


def outcome(encode: Any, name: str, values: dict[str, Any], counter: int) -> tuple[str, Any]:
    try:
        return "ok", encode(name, values, counter)
    except ProtocolError as exc:
        return "error", str(exc)


def value_strategy(sig: Any) -> st.SearchStrategy[Any]:
    """Physical values in, at and beyond the signal's DBC range, of several types."""
    lo = float(sig.minimum) if sig.minimum is not None else -1e6
    hi = float(sig.maximum) if sig.maximum is not None else 1e6
    step = float(sig.scale)
    span = hi - lo
    raw = st.integers(-(1 << sig.length), 1 << sig.length)
    return st.one_of(
        st.floats(lo - 0.1 * span - step, hi + 0.1 * span + step, allow_nan=False),
        raw.map(lambda r: r * step + float(sig.offset)),  # on the grid (also beyond)
        raw.map(lambda r: (r + 0.5) * step + float(sig.offset)),  # halfway: rounding ties
        st.sampled_from([lo, hi, lo - step * 2e-6, hi + step * 2e-6, lo - step * 0.5e-6,
                         hi + step * 0.5e-6]),
        st.integers(math.floor(lo) - 3, math.ceil(hi) + 3),
        st.booleans(),
    )


@pytest.mark.parametrize("name", PLAIN)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_fast_encode_equals_cantools_bytes_or_error(name: str, data: st.DataObject) -> None:
    message = CODEC.message(name)
    values: dict[str, Any] = {}
    for sig in message.signals:
        if sig.name in (CRC_SIGNAL, COUNTER_SIGNAL):
            continue
        if data.draw(st.booleans(), label=f"give {sig.name}"):  # missing ones are 0
            values[sig.name] = data.draw(value_strategy(sig), label=sig.name)
    counter = data.draw(st.integers(0, 40), label="counter")
    fast = outcome(CODEC.encode, name, values, counter)
    reference = outcome(CODEC._encode_cantools, name, values, counter)
    assert fast == reference


@pytest.mark.parametrize("name", PLAIN)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_fast_decode_equals_cantools_values_types_and_order(name: str,
                                                            data: st.DataObject) -> None:
    message = CODEC.message(name)
    frame = data.draw(st.binary(min_size=message.length, max_size=message.length))
    fast = CODEC.decode(message.frame_id, frame)
    reference = CODEC._decode_cantools(message.frame_id, frame)
    assert list(fast) == list(reference)
    for key, value in reference.items():
        assert type(fast[key]) is type(value), key
        assert fast[key] == value, key


@pytest.mark.parametrize("name", PLAIN)
def test_decode_rows_agrees_with_the_fast_scalar_decode(name: str) -> None:
    message = CODEC.message(name)
    rng = np.random.default_rng(7)
    rows = rng.integers(0, 256, size=(64, message.length), dtype=np.uint8)
    columns, _ = CODEC.decode_rows(name, rows)
    for i in range(rows.shape[0]):
        scalar = CODEC.decode(message.frame_id, bytes(rows[i]))
        for key, value in scalar.items():
            assert float(columns[key][i]) == value, (key, i)


ODD_VALUES = [math.nan, math.inf, -math.inf, np.float64(1.0), np.int64(1), "Running", None]


@pytest.mark.parametrize("value", ODD_VALUES, ids=repr)
def test_odd_values_take_the_cantools_path_with_its_result(value: Any) -> None:
    for name in ("Heartbeat", "ForceCommand", "DriveStatus"):
        message = CODEC.message(name)
        first = next(s.name for s in message.signals if s.name not in (CRC_SIGNAL, COUNTER_SIGNAL))
        values = {first: value}
        assert outcome(CODEC.encode, name, values, 3) == outcome(
            CODEC._encode_cantools, name, values, 3)


def test_out_of_range_and_unknown_signals_are_refused_with_the_cantools_text() -> None:
    with pytest.raises(ProtocolError) as fast:
        CODEC.encode("ForceCommand", {"Amplitude": 3300.0, "Frequency": 21.5}, 0)
    assert "Amplitude" in str(fast.value) and "3276.7" in str(fast.value)
    assert str(fast.value) == outcome(CODEC._encode_cantools, "ForceCommand",
                                      {"Amplitude": 3300.0, "Frequency": 21.5}, 0)[1]
    with pytest.raises(ProtocolError, match="Typo"):
        CODEC.encode("Heartbeat", {"Typo": 1}, 0)


def test_multiplexed_messages_have_no_fast_codec_and_still_round_trip() -> None:
    identity = CODEC.message("Identity")
    assert ScalarMessageCodec.build(identity) is None
    data = CODEC.encode("Identity", {"Page": 1, "SerialNumber": 123456}, 5)
    decoded = CODEC.decode(identity.frame_id, data)
    assert decoded["SerialNumber"] == 123456 and decoded[COUNTER_SIGNAL] == 5


def test_wrong_length_decode_takes_the_cantools_path() -> None:
    frame_id = CODEC.frame_id("DriveStatus")
    good = CODEC.encode("DriveStatus", {"DriveTime": 77}, 1)
    assert CODEC.decode(frame_id, good + b"\x00") == CODEC._decode_cantools(frame_id, good + b"\0")
    with pytest.raises(ProtocolError, match="DriveStatus"):
        CODEC.decode(frame_id, good[:4])


@given(frame_id=st.integers(0, 0x7FF), payload=st.binary(max_size=7))
def test_crc8_from_the_id_state_equals_crc8(frame_id: int, payload: bytes) -> None:
    assert crc8_payload(crc8_id_state(frame_id), payload) == crc8(frame_id, payload)


@pytest.mark.parametrize("name", PLAIN)
def test_every_plain_message_has_a_fast_codec_that_takes_in_range_values(name: str) -> None:
    message = CODEC.message(name)
    fast = ScalarMessageCodec.build(message)
    assert fast is not None
    values = {s.name: (s.maximum if s.maximum is not None else 1) for s in message.signals
              if s.name not in (CRC_SIGNAL, COUNTER_SIGNAL)}
    data = fast.encode(values, 9)
    assert data is not None and data == CODEC._encode_cantools(name, values, 9)


@settings(max_examples=60, deadline=None)
@given(frame_id=st.integers(0, 0x7FF), dlc=st.integers(1, 8), seed=st.integers(0, 2**32 - 1),
       n=st.integers(0, 40))
def test_crc8_rows_equals_crc8_row_by_row(frame_id: int, dlc: int, seed: int, n: int) -> None:
    rows = np.random.default_rng(seed).integers(0, 256, size=(n, dlc), dtype=np.uint8)
    from drivers.e2e import crc8_rows

    got = crc8_rows(frame_id, rows)
    assert got.shape == (n,) and got.dtype == np.uint8
    assert got.tolist() == [crc8(frame_id, bytes(row[1:])) for row in rows]
