"""Fast scalar decoding of one frame into its JSON line (the reference for the recorder).

cantools decodes a frame in ~15 us; the recorder has ~25 us per frame in all,
so each DBC message gets a precomputed decoder: the bit fields of
:mod:`drivers.field_table` (derived from the DBC) applied to one little-endian integer, and a
``%``-format template for the JSON (``%r`` of a float is its shortest
round-trip text, so values survive exactly). The arithmetic is the one
cantools uses (``raw * scale + offset``; integers stay integers), so the values
are identical to what cantools decodes from the same frame.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from drivers.codec import DRIVE_TIME_SIGNAL, Codec
from drivers.field_table import FieldBits, payload_fields

SEPARATOR = "\x00"  # between records formatted together (never inside one)
SEPARATOR_BYTES = SEPARATOR.encode()
CHECK_TAIL = '"e2e":"%s","lost_before":%s}'  # the end of every decoded record
TIME_NONE = 0
TIME_FULL = 1
TIME_LOW = 2


@dataclass(frozen=True)
class MessageDecoder:
    """Decoder of one DBC message: its payload fields (:mod:`drivers.field_table`), which
    multiplexer pages carry each, its drive-time field and the JSON template."""

    name: str
    frame_id: int
    length: int
    fields: tuple[FieldBits, ...]
    mux_ids: tuple[frozenset[int] | None, ...]  # per field: the pages that carry it
    template: str | None  # None for multiplexed messages (dict + json.dumps instead)
    mux_field: str | None
    time_kind: int
    time_field: FieldBits | None

    @property
    def time_bits(self) -> int:
        return 0 if self.time_field is None else self.time_field.bits

    def raw_time(self, word: int) -> int:
        return 0 if self.time_field is None else self.time_field.raw(word)

    def values(self, word: int) -> list[int | float]:
        return [f.value(word) for f in self.fields]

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
        for f, pages, v in zip(self.fields, self.mux_ids, values, strict=True):
            if pages is None or mux_value in pages:
                record[f.name] = v
        record["e2e"] = check
        record["lost_before"] = lost
        return json.dumps(record, separators=(",", ":")).encode()


def build_decoders(codec: Codec) -> dict[int, MessageDecoder]:
    """One :class:`MessageDecoder` per DBC message, by frame ID."""
    out: dict[int, MessageDecoder] = {}
    for name in codec.message_names:
        message = codec.message(name)
        fields = payload_fields(codec, name)
        mux_field, pages = codec.multiplexing(name)
        mux_ids = tuple(pages.get(f.name) for f in fields)
        time_layout = codec.drive_time_layout(name)
        time_kind = TIME_NONE if time_layout is None else \
            TIME_FULL if time_layout.name == DRIVE_TIME_SIGNAL else TIME_LOW
        template = None
        if not pages:
            parts = ['{"drive_time_us":%s']
            parts += [f'"{f.name}":' + ("%d" if f.integral else "%r") for f in fields]
            template = ",".join(parts) + "," + CHECK_TAIL % ("%s", "%d")
        out[int(message.frame_id)] = MessageDecoder(
            name=name, frame_id=int(message.frame_id), length=int(message.length),
            fields=fields, mux_ids=mux_ids, template=template, mux_field=mux_field,
            time_kind=time_kind,
            time_field=None if time_layout is None else FieldBits.of(time_layout),
        )
    return out
