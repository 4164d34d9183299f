"""Decoding a batch of frames at once: drive times and the decoded JSON records.

:class:`BatchDecoder` gives, for the E2E-usable frames of a batch, exactly what
:meth:`bench.recording.frame_decoder.MessageDecoder.to_json` gives frame by frame,
with numpy over the whole batch:

* the frames are grouped by message with one stable sort, so each message is a slice;
* every field of every frame comes out of one (frames, fields) matrix, from the
  per-message tables of :class:`drivers.field_table.FieldTable` (derived from the DBC;
  the arithmetic cantools uses: ``raw * scale + offset``, integers stay integers);
* the text of narrow float fields is remembered per raw value (a float's ``repr``
  is most of the cost of its JSON, and the value is a function of the raw bits);
* each message's records are one ``%`` over its template, repeated;
* drive times are placed with one running reference over arrival order (the last
  full DriveTime, kept between batches), by :mod:`drivers.drive_time`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from bench.recording.frame_check import CHECKS
from bench.recording.frame_decoder import (
    CHECK_TAIL,
    SEPARATOR,
    SEPARATOR_BYTES,
    TIME_FULL,
    TIME_LOW,
    TIME_NONE,
    MessageDecoder,
)
from drivers.drive_time import place_low_bits, unwrap
from drivers.e2e import FrameCheck
from drivers.field_table import WORD_BYTES, FieldTable, frame_words

CACHED_BITS = 16  # float fields this narrow keep the text of each raw value seen (<= 64 Ki)
_CHECK_NAMES = np.array([c.value for c in CHECKS], dtype=object)


@dataclass(frozen=True)
class DecodedFrames:
    """What :meth:`BatchDecoder.decode` gives for a batch of frames."""

    drive_us: npt.NDArray[np.int64]  # drive time per frame (full timeline), where ``known``
    known: npt.NDArray[np.bool_]
    records: list[bytes]  # the JSON records, grouped by message
    json_frame: npt.NDArray[np.intp]  # per JSON record: the index of its frame


def _matrix_ready(dec: MessageDecoder) -> bool:
    """Whether the tables can decode ``dec`` (otherwise the scalar path: multiplexed,
    longer than 8 bytes, or fields that do not fit a 64-bit word as int64)."""
    return (dec.template is not None and dec.length <= WORD_BYTES and bool(dec.fields)
            and all(f.fits_word for f in dec.fields))


def _cached(dec: MessageDecoder) -> list[bool]:
    return [not f.integral and f.mask.bit_length() <= CACHED_BITS for f in dec.fields]


def _text_template(dec: MessageDecoder) -> str:
    """``dec.template`` with ``%s`` (text given) for the cached float fields' ``%r``."""
    assert dec.template is not None
    head, *rest = dec.template.split(',"')
    for j, is_cached in enumerate(_cached(dec)):
        if is_cached:
            assert rest[j].endswith(":%r")
            rest[j] = rest[j][:-2] + "%s"
    return ',"'.join([head, *rest])


def _ok_template(template: str) -> str:
    """``template`` with the E2E part of a frame without loss filled in."""
    tail = CHECK_TAIL % ("%s", "%d")
    assert template.endswith(tail)
    return template[:-len(tail)] + CHECK_TAIL % (FrameCheck.OK.value, 0)


class BatchDecoder:
    """Decodes batches of frames in arrival order into JSON records and drive times."""

    def __init__(self, decoders: Mapping[int, MessageDecoder]) -> None:
        self.decoders = dict(decoders)
        self.drive_ref_us: int | None = None
        ids = sorted(self.decoders)
        decs = [self.decoders[i] for i in ids]
        self._ids = np.array(ids, dtype=np.int64)
        self._kinds = np.array([d.time_kind for d in decs], dtype=np.int8)
        self._bits = np.array([d.time_bits for d in decs], dtype=np.int64)
        self._ready = [_matrix_ready(d) for d in decs]
        self._table = FieldTable([d.fields if ok else () for d, ok in zip(decs, self._ready,
                                                                            strict=True)])
        self._cache_base = np.full(self._table.shift.shape, -1, dtype=np.int64)  # -1: none
        self._time_column = np.zeros(len(decs), dtype=np.intp)
        self._template: list[str] = []
        self._template_ok: list[str] = []
        cache_size = 0
        for row, dec in enumerate(decs):
            ready = self._ready[row]
            self._template.append(_text_template(dec) if ready else "")
            self._template_ok.append(_ok_template(self._template[-1]) if ready else "")
            if not ready:
                continue
            for j, (f, cached) in enumerate(zip(dec.fields, _cached(dec), strict=True)):
                if cached:
                    self._cache_base[row, j] = cache_size
                    cache_size += f.mask + 1
                if dec.time_field is not None and f.name == dec.time_field.name:
                    self._time_column[row] = j

        self._texts = np.empty(cache_size, dtype=object)
        self._text_known = np.zeros(cache_size, dtype=bool)

    def decode(self, frame_id: npt.NDArray[Any], usable: npt.NDArray[np.bool_],
               codes: npt.NDArray[np.int8], lost: npt.NDArray[np.int64],
               payload: npt.NDArray[np.uint8], long_payloads: Mapping[int, bytes]
               ) -> DecodedFrames:
        """Decode the ``usable`` frames (DBC IDs, E2E ok; ``codes`` index
        :data:`~bench.recording.frame_check.CHECKS`) into one JSON record each; the
        records come out grouped by message (``json_frame`` gives each one's frame)."""
        n = int(frame_id.shape[0])
        words = frame_words(payload)
        members = usable.nonzero()[0]
        ids = frame_id[members].astype(np.int64)
        order = np.argsort(ids, kind="stable")
        members, ids = members[order], ids[order]
        rows = np.searchsorted(self._ids, ids)
        heads = [0, *((ids[1:] != ids[:-1]).nonzero()[0] + 1).tolist()] if ids.size else []
        tails = [*heads[1:], int(members.shape[0])] if heads else []
        raw, values, texts = self._matrix(words[members], rows)
        raw_time = raw[np.arange(members.shape[0]), self._time_column[rows]]
        scalar_groups = [(h, t) for h, t, r in zip(heads, tails, rows[heads].tolist(),
                                                  strict=True) if not self._ready[r]]
        for head, tail in scalar_groups:  # multiplexed (Identity) or wide: rare
            dec = self.decoders[int(ids[head])]
            if dec.time_kind != TIME_NONE:
                raw_time[head:tail] = [dec.raw_time(_word(i, words, long_payloads))
                                       for i in members[head:tail].tolist()]
        drive_us, known = self._place_times(members, raw_time, rows, n)
        drive_all: list[Any] = drive_us[members].tolist()
        if not known[members].all():
            for j in (~known[members]).nonzero()[0].tolist():
                drive_all[j] = None
        all_ok = not lost.any()  # usable frames with lost == 0 are exactly the OK ones
        checks = ["ok"] * members.shape[0] if all_ok else _CHECK_NAMES[codes[members]].tolist()
        lost_all = [0] * members.shape[0] if all_ok else lost[members].tolist()
        parts: list[bytes] = []
        for head, tail, row in zip(heads, tails, rows[heads].tolist(), strict=True):
            drive = drive_all[head:tail]
            if not self._ready[row]:
                dec = self.decoders[int(ids[head])]
                parts.append(SEPARATOR_BYTES.join([
                    dec.to_json(_word(i, words, long_payloads), t, c, k) for i, t, c, k in zip(
                        members[head:tail].tolist(), drive, checks[head:tail],
                        lost_all[head:tail], strict=True)]))
                continue
            dec = self.decoders[int(ids[head])]
            columns = []
            for j, (f, base) in enumerate(zip(dec.fields, self._cache_base[row].tolist(),
                                              strict=False)):
                source = raw if f.integral else texts if base >= 0 else values
                columns.append(source[head:tail, j].tolist())
            if all_ok:
                parts.append(_format_group(self._template_ok[row], drive, columns))
            else:
                parts.append(_format_group(self._template[row], drive, columns,
                                           checks[head:tail], lost_all[head:tail]))
        records = SEPARATOR_BYTES.join(parts).split(SEPARATOR_BYTES) if parts else []
        if len(records) != members.shape[0]:  # pragma: no cover - a NUL in a record
            raise ValueError("decoded JSON records contain NUL bytes")
        return DecodedFrames(drive_us, known, records, members)

    def _matrix(self, words: npt.NDArray[np.uint64], rows: npt.NDArray[np.intp]
                ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[Any]]:
        """Every field of every frame: raw (sign-extended) values, scaled values, and the
        text of the cached float fields (object array; None elsewhere)."""
        unsigned, raw, values = self._table.decode(words, rows)
        texts = np.empty(raw.shape, dtype=object)
        base = self._cache_base[rows]
        cached = base >= 0
        if cached.any():
            keys = base[cached] + unsigned[cached]
            new = ~self._text_known[keys]
            if new.any():
                fresh = new.nonzero()[0]
                self._texts[keys[fresh]] = list(map(repr, values[cached][fresh].tolist()))
                self._text_known[keys[fresh]] = True
            texts[cached] = self._texts[keys]
        return raw, values, texts

    def _place_times(self, members: npt.NDArray[np.intp], raw_time: npt.NDArray[np.int64],
                     rows: npt.NDArray[np.intp], n: int
                     ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
        """Drive times on the full timeline, with one running reference over arrival order:
        each full DriveTime extends the last one (u32 unwrap), each low-bits time is placed
        next to the last full one before it (as :func:`drivers.drive_time.place_low_bits`)."""
        kind = np.zeros(n, dtype=np.int8)
        kind[members] = self._kinds[rows]
        times_all = np.zeros(n, dtype=np.int64)
        times_all[members] = raw_time
        bits = np.zeros(n, dtype=np.int64)
        bits[members] = self._bits[rows]
        drive_us = np.zeros(n, dtype=np.int64)
        known = np.zeros(n, dtype=bool)
        ref = self.drive_ref_us
        full = (kind == TIME_FULL).nonzero()[0]
        times = np.zeros(0, dtype=np.int64)
        if full.size:  # each full time extends the one before it (the last of the batch
            # before, for the first): one unwrap over the reference and the batch's times
            raw = times_all[full]
            if ref is None:
                times = unwrap(raw, int(bits[full[0]]))
            else:
                times = unwrap(np.concatenate([[ref], raw]), int(bits[full[0]]))[1:]
            drive_us[full] = times
            known[full] = True
            self.drive_ref_us = int(times[-1])
        low = (kind == TIME_LOW).nonzero()[0]
        if low.size:
            before = np.searchsorted(full, low) - 1
            if ref is None:
                low, before = low[before >= 0], before[before >= 0]
            if low.size:
                fallback = np.int64(0 if ref is None else ref)
                refs = (np.where(before >= 0, times[np.maximum(before, 0)], fallback)
                        if times.size else np.full(low.shape[0], fallback))
                drive_us[low] = place_low_bits(times_all[low], refs, bits[low])
                known[low] = True
        before_zero = known & (drive_us < 0)  # placed before drive time 0 (a frame out of
        if before_zero.any():  # order ahead of the first full time): no drive time, kept
            known[before_zero] = False
            drive_us[before_zero] = 0
        return drive_us, known


def _word(i: int, words: npt.NDArray[np.uint64], long_payloads: Mapping[int, bytes]) -> int:
    data = long_payloads.get(i)
    return int(words[i]) if data is None else int.from_bytes(data, "little")


def _format_group(template: str, drive: Sequence[Any], columns: Sequence[list[Any]],
                  checks: Sequence[str] | None = None, lost: Sequence[int] | None = None
                  ) -> bytes:
    """``template`` filled for each frame of one message, NUL separated, with one ``%``
    (values interleaved by slice assignment, no Python loop per value); without
    ``checks`` and ``lost`` the template has them filled in."""
    count = len(drive)
    width = len(columns) + (1 if checks is None else 3)
    flat: list[Any] = [None] * (count * width)
    flat[0::width] = ["null" if t is None else t for t in drive] if None in drive else drive
    for j, column in enumerate(columns):
        flat[1 + j::width] = column
    if checks is not None and lost is not None:
        flat[width - 2::width] = checks
        flat[width - 1::width] = lost
    return (SEPARATOR.join([template] * count) % tuple(flat)).encode()
