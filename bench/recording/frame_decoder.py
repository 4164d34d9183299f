"""Fast scalar decoding of one frame into its JSON line (the reference for the recorder).

cantools decodes a frame in ~15 us; the recorder has ~25 us per frame in all,
so each DBC message gets a precomputed decoder: the bit fields from
:meth:`drivers.codec.Codec.layout` applied to one little-endian integer, and a
``%``-format template for the JSON (``%r`` of a float is its shortest
round-trip text, so values survive exactly). The arithmetic is the one
cantools uses (``raw * scale + offset``; integers stay integers), so the values
are identical to what cantools decodes from the same frame.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from bench.recording.schemas import DRIVE_TIME_LOW_SIGNAL, DRIVE_TIME_SIGNAL
from drivers.codec import E2E_SIGNALS, Codec

SEPARATOR = "\x00"  # between records formatted together (never inside one)
SEPARATOR_BYTES = SEPARATOR.encode()
CHECK_TAIL = '"e2e":"%s","lost_before":%s}'  # the end of every decoded record
TIME_NONE = 0
TIME_FULL = 1
TIME_LOW = 2


@dataclass(frozen=True)
class FieldSpec:
    """One payload signal as the decoder needs it."""

    name: str
    start: int
    mask: int
    sign_limit: int  # raw >= sign_limit is negative (2**length when unsigned: never)
    modulus: int
    scale: float
    offset: float
    integral: bool
    mux_ids: frozenset[int] | None


@dataclass(frozen=True)
class MessageDecoder:
    """Decoder of one DBC message."""

    name: str
    frame_id: int
    length: int
    fields: tuple[FieldSpec, ...]
    template: str | None  # None for multiplexed messages (dict + json.dumps instead)
    mux_field: str | None
    time_kind: int
    time_start: int
    time_mask: int
    time_bits: int

    def raw_time(self, word: int) -> int:
        return (word >> self.time_start) & self.time_mask

    def values(self, word: int) -> list[int | float]:
        out: list[int | float] = []
        append = out.append
        for f in self.fields:
            raw = (word >> f.start) & f.mask
            if raw >= f.sign_limit:
                raw -= f.modulus
            append(raw if f.integral else raw * f.scale + f.offset)
        return out

    def to_json(self, word: int, drive_time_us: int | None, check: str, lost: int) -> bytes:
        values = self.values(word)
        dt = "null" if drive_time_us is None else str(drive_time_us)
        if self.template is not None:
            return (self.template % (dt, *values, check, lost)).encode()
        return self._mux_json(values, drive_time_us, check, lost)

    def _mux_json(self, values: list[int | float], drive_time_us: int | None, check: str,
                  lost: int) -> bytes:
        record: dict[str, Any] = {"drive_time_us": drive_time_us}
        mux_value = None
        if self.mux_field is not None:
            mux_value = values[[f.name for f in self.fields].index(self.mux_field)]
        for f, v in zip(self.fields, values, strict=True):
            if f.mux_ids is None or mux_value in f.mux_ids:
                record[f.name] = v
        record["e2e"] = check
        record["lost_before"] = lost
        return json.dumps(record, separators=(",", ":")).encode()


def build_decoders(codec: Codec) -> dict[int, MessageDecoder]:
    """One :class:`MessageDecoder` per DBC message, by frame ID."""
    out: dict[int, MessageDecoder] = {}
    for name in codec.message_names:
        message = codec.message(name)
        by_name = {s.name: s for s in message.signals}
        fields: list[FieldSpec] = []
        mux_field = None
        multiplexed = False
        time_kind, time_start, time_mask, time_bits = TIME_NONE, 0, 0, 0
        for lay in codec.layout(name):
            if lay.name in E2E_SIGNALS:
                continue
            sig = by_name[lay.name]
            mux_ids = frozenset(int(i) for i in sig.multiplexer_ids) if sig.multiplexer_ids \
                else None
            multiplexed = multiplexed or mux_ids is not None
            if sig.is_multiplexer:
                mux_field = lay.name
            fields.append(FieldSpec(
                name=lay.name, start=lay.start, mask=(1 << lay.length) - 1,
                sign_limit=(1 << (lay.length - 1)) if lay.signed else (1 << lay.length) + 1,
                modulus=1 << lay.length, scale=sig.scale, offset=sig.offset,
                integral=lay.integral, mux_ids=mux_ids,
            ))
            if lay.name in (DRIVE_TIME_SIGNAL, DRIVE_TIME_LOW_SIGNAL) and lay.integral:
                time_kind = TIME_FULL if lay.name == DRIVE_TIME_SIGNAL else TIME_LOW
                time_start, time_mask, time_bits = lay.start, (1 << lay.length) - 1, lay.length
        template = None
        if not multiplexed:
            parts = ['{"drive_time_us":%s']
            parts += [f'"{f.name}":' + ("%d" if f.integral else "%r") for f in fields]
            template = ",".join(parts) + "," + CHECK_TAIL % ("%s", "%d")
        out[int(message.frame_id)] = MessageDecoder(
            name=name, frame_id=int(message.frame_id), length=int(message.length),
            fields=tuple(fields), template=template, mux_field=mux_field,
            time_kind=time_kind, time_start=time_start, time_mask=time_mask,
            time_bits=time_bits,
        )
    return out
