"""The payload fields of DBC messages as integer arithmetic on a frame's little-endian word.

Every fast decoder of many frames (the recorder's JSON records) takes its bit positions,
masks, signs and scales from here, derived from :meth:`drivers.codec.Codec.layout`:

* :class:`FieldBits`: one field of one message, for frames decoded one at a time;
* :class:`FieldTable`: the fields of several messages as ``(message, field)`` arrays, so
  frames of mixed messages are decoded in one numpy step (``raw * scale + offset``, the
  arithmetic cantools uses; unscaled fields stay integers).

Frames of up to 8 bytes are one ``uint64`` word (:func:`frame_words`); longer frames (CAN
FD) are Python integers (``int.from_bytes(data, "little")``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from drivers.codec import E2E_SIGNALS, Codec, SignalLayout

WORD_BYTES = 8
_UNSIGNED = 1 << 62  # sign limit of fields that are not signed (never reached)


@dataclass(frozen=True)
class FieldBits:
    """One payload field: where its bits are and how the raw value becomes a value."""

    name: str
    start: int
    mask: int
    sign_limit: int  # raw >= sign_limit is negative (2**length + 1 when unsigned: never)
    modulus: int
    scale: float
    offset: float
    integral: bool

    @classmethod
    def of(cls, sig: SignalLayout) -> FieldBits:
        return cls(name=sig.name, start=sig.start, mask=(1 << sig.length) - 1,
                   sign_limit=(1 << (sig.length - 1)) if sig.signed else (1 << sig.length) + 1,
                   modulus=1 << sig.length, scale=sig.scale, offset=sig.offset,
                   integral=sig.integral)

    @property
    def bits(self) -> int:
        return self.modulus.bit_length() - 1

    def raw(self, word: int) -> int:
        """The field's raw value (sign-extended) in a frame's word."""
        raw = (word >> self.start) & self.mask
        return raw - self.modulus if raw >= self.sign_limit else raw

    def value(self, word: int) -> int | float:
        """The field's value in a frame's word (integers stay integers)."""
        raw = self.raw(word)
        return raw if self.integral else raw * self.scale + self.offset

    @property
    def fits_word(self) -> bool:
        """Whether the field lies in a 64-bit word and its raw values fit an int64."""
        return self.start + self.bits <= 64 and self.modulus <= _UNSIGNED


def payload_fields(codec: Codec, name: str) -> tuple[FieldBits, ...]:
    """The payload fields of message ``name`` (DBC order, E2E signals left out)."""
    return tuple(FieldBits.of(sig) for sig in codec.layout(name) if sig.name not in E2E_SIGNALS)


def frame_words(payload: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint64]:
    """The little-endian word of each frame of ``payload`` ``(n, 8)`` (zero padded)."""
    n = payload.shape[0]
    words: npt.NDArray[np.uint64] = np.ascontiguousarray(payload, dtype=np.uint8).view(
        "<u8").reshape(n)
    return words


class FieldTable:
    """The fields of several messages (rows) as arrays; see the module docstring."""

    def __init__(self, fields: Sequence[Sequence[FieldBits]]) -> None:
        width = max([len(f) for f in fields] + [1])
        shape = (len(fields), width)
        self.shift = np.zeros(shape, dtype=np.uint64)
        self.mask = np.zeros(shape, dtype=np.uint64)
        self.sign_limit = np.full(shape, _UNSIGNED, dtype=np.int64)
        self.modulus = np.zeros(shape, dtype=np.int64)
        self.scale = np.ones(shape, dtype=np.float64)
        self.offset = np.zeros(shape, dtype=np.float64)
        for row, message_fields in enumerate(fields):
            for j, f in enumerate(message_fields):
                self.shift[row, j], self.mask[row, j] = f.start, f.mask
                if f.sign_limit <= f.mask:
                    self.sign_limit[row, j] = f.sign_limit
                self.modulus[row, j] = f.modulus
                if not f.integral:
                    self.scale[row, j], self.offset[row, j] = f.scale, f.offset
        self._signed = bool((self.sign_limit != _UNSIGNED).any())

    def decode(self, words: npt.NDArray[np.uint64], rows: npt.NDArray[np.intp]
               ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64],
                          npt.NDArray[np.float64]]:
        """Every field of frames ``words`` of messages ``rows`` (row index per frame):
        ``(unsigned raw, sign-extended raw, raw * scale + offset)``, each ``(frames,
        fields)``; columns past a message's fields are 0."""
        unsigned = ((words[:, None] >> self.shift[rows]) & self.mask[rows]).astype(np.int64)
        raw = unsigned
        if self._signed:
            limit = self.sign_limit[rows]
            raw = np.where(unsigned >= limit, unsigned - self.modulus[rows], unsigned)
        values: npt.NDArray[np.float64] = raw * self.scale[rows] + self.offset[rows]
        return unsigned, raw, values


__all__ = ["WORD_BYTES", "FieldBits", "FieldTable", "frame_words", "payload_fields"]
