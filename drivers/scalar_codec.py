"""The fast scalar path of the codec: one frame at a time without a cantools call per frame.

cantools encodes and decodes through several layers (signal gathering, range checks,
bitstruct packing); at a few microseconds per signal that is the bench's per-frame
cost for commands, grants and status frames. :class:`ScalarMessageCodec` precomputes,
from the same cantools message, each signal's bit position, mask, conversion and
range limits once, and then does the same arithmetic in a few integer operations:

* encode: the raw value is cantools' own conversion (``round((value - offset) /
  scale)``, Python's round-half-to-even, which is also ``numpy.rint`` of
  :meth:`drivers.codec.Codec.encode_rows`; integer conversions round, the
  ``divmod`` exact path of cantools' integer scaling is kept), the range check is
  cantools' (``minimum - |scale| 1e-6 <= value <= maximum + |scale| 1e-6``, skipped
  for a raw value of the signal's value table), then the raw value is placed
  little-endian;
* decode: ``raw * scale + offset`` (the raw integer itself for unscaled signals),
  as cantools' ``decode(..., decode_choices=False, scaling=True)``.

It only takes the plain cases and says so by returning ``None``: a value that is not
an ``int``/``float``, an unknown signal name, a value that fails a check or does not
fit its bits, or data of the wrong length. The caller then takes the cantools path,
which gives the answer or raises its own error, so errors (and their wording) are
exactly those of cantools. Messages it cannot describe (multiplexed, float or
big-endian signals) get no fast codec at all (:meth:`ScalarMessageCodec.build`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from drivers.e2e import COUNTER_MODULO, crc8_id_state, crc8_payload

CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "Counter"
_E2E = (CRC_SIGNAL, COUNTER_SIGNAL)
# the conversions of cantools (cantools.database.conversion), by how the raw value is found
IDENTITY, LINEAR_INTEGER, LINEAR = 0, 1, 2
_PLAIN_TYPES = (int, float, bool)  # other numeric types (numpy scalars) go through cantools


@dataclass(frozen=True)
class ScalarSignal:
    """One signal's layout, conversion and limits, as cantools applies them."""

    name: str
    start: int
    mask: int
    sign_bit: int  # 0 for unsigned signals
    kind: int  # IDENTITY, LINEAR_INTEGER or LINEAR
    scale: Any  # cantools' own scale and offset objects (int or float), for equal results
    offset: Any
    low: float | None  # cantools' range check: minimum - |scale| * 1e-6
    high: float | None  # maximum + |scale| * 1e-6
    raw_low: int
    raw_high: int
    choices: frozenset[int]  # raw values of the value table (skip the range check)


class ScalarMessageCodec:
    """Encode and decode one non-multiplexed message (see the module docstring)."""

    __slots__ = ("_counter_start", "_crc_state", "_known", "_payload", "_signals", "frame_id",
                 "length", "name")

    def __init__(self, name: str, frame_id: int, length: int,
                 signals: tuple[ScalarSignal, ...]) -> None:
        self.name = name
        self.frame_id = frame_id
        self.length = length
        self._signals = signals
        self._payload = tuple((s.name, s.start, s.mask, s.kind, s.scale, s.offset, s.low, s.high,
                               s.raw_low, s.raw_high, s.choices)
                              for s in signals if s.name not in _E2E)
        self._known = frozenset(s.name for s in signals)
        self._crc_state = crc8_id_state(frame_id)
        self._counter_start = next(s.start for s in signals if s.name == COUNTER_SIGNAL)

    @classmethod
    def build(cls, message: Any) -> ScalarMessageCodec | None:
        """The fast codec of a cantools message, or ``None`` if it is not a plain one."""
        if message.is_multiplexed() or getattr(message, "is_container", False):
            return None
        signals = []
        for sig in message.signals:
            layout = _signal(sig)
            if layout is None:
                return None
            signals.append(layout)
        names = [s.name for s in signals]
        if COUNTER_SIGNAL not in names or CRC_SIGNAL not in names:
            return None
        return cls(str(message.name), int(message.frame_id), int(message.length), tuple(signals))

    def encode(self, signals: Mapping[str, float], counter: int) -> bytes | None:
        """Frame data with counter and CRC, or ``None``: take the cantools path instead.

        Signals not given are 0 (as :meth:`drivers.codec.Codec.encode` fills them);
        given CRC and Counter values are replaced, as there.
        """
        known = self._known
        for key in signals:
            if key not in known:
                return None
        get = signals.get
        word = (counter % COUNTER_MODULO) << self._counter_start
        try:
            for (name, start, mask, kind, scale, offset, low, high, raw_low, raw_high,
                 choices) in self._payload:
                value = get(name, 0)
                if type(value) not in _PLAIN_TYPES:
                    return None
                if kind == IDENTITY:
                    raw = round(value)
                elif kind == LINEAR:
                    raw = round((value - offset) / scale)
                else:
                    shifted = value - offset
                    quotient, remainder = divmod(shifted, scale)
                    raw = round(quotient if remainder == 0 else shifted / scale)
                if raw not in choices and ((low is not None and value < low)
                                           or (high is not None and value > high)):
                    return None
                if raw < raw_low or raw > raw_high:
                    return None
                word |= (raw & mask) << start
        except (ValueError, OverflowError, ZeroDivisionError, TypeError):
            return None  # NaN, infinities: cantools raises its own error
        data = bytearray(word.to_bytes(self.length, "little"))
        data[0] = crc8_payload(self._crc_state, data[1:])
        return bytes(data)

    def decode(self, data: bytes | bytearray) -> dict[str, float] | None:
        """All signals of the frame (raw enums as integers), or ``None`` for a wrong length."""
        if len(data) != self.length:
            return None
        word = int.from_bytes(data, "little")
        values: dict[str, float] = {}
        for sig in self._signals:
            raw = (word >> sig.start) & sig.mask
            if raw & sig.sign_bit:
                raw -= sig.mask + 1
            values[sig.name] = raw if sig.kind == IDENTITY else raw * sig.scale + sig.offset
        return values


def _signal(sig: Any) -> ScalarSignal | None:
    """The layout of a cantools signal, or ``None`` if the fast path does not cover it."""
    conversion = sig.conversion
    inner = getattr(conversion, "_conversion", conversion)  # a value table wraps a conversion
    kind = {"IdentityConversion": IDENTITY, "LinearIntegerConversion": LINEAR_INTEGER,
            "LinearConversion": LINEAR}.get(type(inner).__name__)
    if (kind is None or conversion.is_float or sig.byte_order != "little_endian"
            or sig.multiplexer_ids or sig.is_multiplexer):
        return None
    length = int(sig.length)
    signed = bool(sig.is_signed)
    tolerance = abs(conversion.scale) * 1e-6
    return ScalarSignal(
        name=str(sig.name), start=int(sig.start), mask=(1 << length) - 1,
        sign_bit=(1 << (length - 1)) if signed else 0, kind=kind,
        scale=inner.scale, offset=inner.offset,
        low=None if sig.minimum is None else sig.minimum - tolerance,
        high=None if sig.maximum is None else sig.maximum + tolerance,
        raw_low=-(1 << (length - 1)) if signed else 0,
        raw_high=(1 << (length - 1)) - 1 if signed else (1 << length) - 1,
        choices=frozenset(int(k) for k in (conversion.choices or {})),
    )


__all__ = ["ScalarMessageCodec", "ScalarSignal"]
