"""The vectorised path of the codec: many frames of one message as numpy rows.

:class:`MessageRows` encodes and decodes ``(n, dlc)`` frames of one message with the bit
layout :class:`drivers.codec.Codec` reads from the DBC (``SignalLayout``): the payload
signals in a few 2-D numpy operations, then the counter and the CRC of
:mod:`drivers.e2e`. Values are those of the scalar path (cantools' arithmetic).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from drivers.e2e import counter_values, crc8_rows
from drivers.errors import ProtocolError
from drivers.signal_layout import COUNTER_SIGNAL, CRC_SIGNAL, E2E_SIGNALS, SignalLayout


@dataclass(frozen=True)
class _MatrixLayout:
    """The payload signals of one message as arrays (see :meth:`MessageRows._encode_matrix`)."""

    names: tuple[str, ...]
    integral: npt.NDArray[np.bool_]
    scale: npt.NDArray[np.float64]
    offset: npt.NDArray[np.float64]
    low: npt.NDArray[np.int64]
    high: npt.NDArray[np.int64]
    mask: npt.NDArray[np.int64]
    shift: npt.NDArray[np.uint64]
    counter_shift: np.uint64


def _words(rows: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint64]:
    """The little-endian word of each of ``(n, w)`` rows, ``w <= 8``."""
    n = rows.shape[0]
    padded = np.zeros((n, 8), dtype=np.uint8)
    padded[:, : rows.shape[1]] = rows
    words: npt.NDArray[np.uint64] = padded.view("<u8").reshape(n)
    return words


def _field(word: npt.NDArray[np.uint64], sig: SignalLayout) -> npt.NDArray[np.int64]:
    """The raw (sign-extended) field ``sig`` of each word."""
    raw = ((word >> np.uint64(sig.start)) & np.uint64((1 << sig.length) - 1)).astype(np.int64)
    if sig.signed:
        raw = np.where(raw >= (1 << (sig.length - 1)), raw - (1 << sig.length), raw)
    return raw


def raw_field_rows(sig: SignalLayout, rows: npt.NDArray[np.uint8]) -> npt.NDArray[np.int64]:
    """The raw (sign-extended, unscaled) field ``sig`` of ``(n, w)`` rows, ``w <= 8``."""
    return _field(_words(rows), sig)


class MessageRows:
    """Encode and decode ``(n, dlc)`` frames of one message (see the module docstring)."""

    def __init__(self, name: str, frame_id: int, length: int,
                 layouts: tuple[SignalLayout, ...]) -> None:
        self.name = name
        self.frame_id = frame_id
        self.length = length
        self._layouts = layouts
        self._counter = next(s for s in layouts if s.name == COUNTER_SIGNAL)
        self._matrix: _MatrixLayout | None = None
        self._matrix_known = False

    def encode(self, columns: Mapping[str, npt.ArrayLike],
               counters: npt.ArrayLike) -> npt.NDArray[np.uint8]:
        """``n`` frames from value columns and counters (see :meth:`Codec.encode_rows`)."""
        counter_arr = np.asarray(counters, dtype=np.int64)
        n = counter_arr.shape[0]
        matrix = self._matrix_layout()
        if matrix is not None and n:
            word = self._encode_matrix(matrix, columns, counter_arr, n)
            if word is not None:
                rows = word.astype("<u8").view(np.uint8).reshape(n, 8)[:, : self.length].copy()
                rows[:, 0] = crc8_rows(self.frame_id, rows)
                return rows
        word = np.zeros(n, dtype=np.uint64)
        for sig in self._layouts:
            if sig.name == CRC_SIGNAL:
                continue
            if sig.name == COUNTER_SIGNAL:
                raw = counter_values(counter_arr)
            else:
                if sig.name not in columns:
                    raise ProtocolError(f"encode_rows({self.name}): missing column {sig.name!r}")
                raw = self._to_raw(sig, np.asarray(columns[sig.name]), n)
            mask = np.int64((1 << sig.length) - 1) if sig.length < 64 else np.int64(-1)
            word |= (raw & mask).astype(np.uint64) << np.uint64(sig.start)
        rows = word.astype("<u8").view(np.uint8).reshape(n, 8)[:, : self.length].copy()
        rows[:, 0] = crc8_rows(self.frame_id, rows)
        return rows

    def decode(self, rows: npt.NDArray[np.uint8]
               ) -> tuple[dict[str, npt.NDArray[Any]], npt.NDArray[np.bool_]]:
        """Value columns and a CRC-ok mask of ``(n, dlc)`` frames (see
        :meth:`Codec.decode_rows`)."""
        rows = np.ascontiguousarray(rows, dtype=np.uint8)
        if rows.ndim != 2 or rows.shape[1] != self.length:
            raise ProtocolError(
                f"expected rows of {self.length} bytes for {self.name}, "
                f"but got shape {rows.shape}"
            )
        word = _words(rows)
        crc_ok = rows[:, 0] == crc8_rows(self.frame_id, rows)
        columns: dict[str, npt.NDArray[Any]] = {}
        for sig in self._layouts:
            values = _field(word, sig)
            if sig.integral:
                columns[sig.name] = values
            else:
                columns[sig.name] = values * sig.scale + sig.offset
        return columns, crc_ok

    def _matrix_layout(self) -> _MatrixLayout | None:
        """Per-message constants for encoding all signals in a few 2-D numpy operations."""
        if self._matrix_known:
            return self._matrix
        sigs = tuple(s for s in self._layouts if s.name not in E2E_SIGNALS)
        layout = None
        if all(s.length <= 52 for s in sigs):  # raw values exact in float64
            layout = _MatrixLayout(
                names=tuple(s.name for s in sigs),
                integral=np.array([s.integral for s in sigs]),
                scale=np.array([s.scale for s in sigs]),
                offset=np.array([s.offset for s in sigs]),
                low=np.array([s.raw_range[0] for s in sigs]),
                high=np.array([s.raw_range[1] for s in sigs]),
                mask=np.array([(1 << s.length) - 1 for s in sigs], dtype=np.int64),
                shift=np.array([s.start for s in sigs], dtype=np.uint64),
                counter_shift=np.uint64(self._counter.start),
            )
        self._matrix, self._matrix_known = layout, True
        return layout

    def _encode_matrix(self, m: _MatrixLayout, columns: Mapping[str, npt.ArrayLike],
                       counters: npt.NDArray[np.int64], n: int) -> npt.NDArray[np.uint64] | None:
        """The payload and counter of ``n`` frames as words; ``None``: take the per-signal
        path (a missing column, or a value out of range: it raises the error)."""
        if any(k not in columns for k in m.names):
            return None
        values = np.empty((n, len(m.names)), dtype=np.float64)
        for j, key in enumerate(m.names):
            values[:, j] = columns[key]  # broadcasts scalars, converts like astype
        scaled = np.rint((values - m.offset) / m.scale)
        raw_f = np.where(m.integral, np.trunc(values), scaled)  # astype(int64) truncates
        if not np.all((raw_f >= m.low) & (raw_f <= m.high)):  # also catches NaN
            return None
        raw = raw_f.astype(np.int64)
        word: npt.NDArray[np.uint64] = np.bitwise_or.reduce(
            (raw & m.mask).astype(np.uint64) << m.shift, axis=1)
        word |= counter_values(counters).astype(np.uint64) << m.counter_shift
        return word

    def _to_raw(self, sig: SignalLayout, values: npt.NDArray[Any], n: int
                ) -> npt.NDArray[np.int64]:
        name = self.name
        if values.shape != (n,):
            values = np.broadcast_to(values, (n,))
        if sig.integral:
            raw = values.astype(np.int64)
        else:
            raw = np.rint((values.astype(np.float64) - sig.offset) / sig.scale).astype(np.int64)
        lo, hi = sig.raw_range
        if n and (raw.min() < lo or raw.max() > hi):
            bad = values[(raw < lo) | (raw > hi)][0]
            phys_lo, phys_hi = sig.carried_range
            raise ProtocolError(
                f"{name}.{sig.name}: expected a value in [{phys_lo:g}, {phys_hi:g}] {sig.unit}, "
                f"but got {float(bad):g}"
            )
        return raw


__all__ = ["MessageRows", "raw_field_rows"]
