"""Drive time on the wire: microseconds, uint32 (wrapping) or its low 20 bits.

Frames carry drive time modulo 2**32 (DriveTime) or modulo 2**20 (DriveTimeLow).
These functions put such values back on one monotonic int64 timeline.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FULL_BITS = 32
LOW_BITS = 20
US_PER_S = 1_000_000


def unwrap(values: npt.ArrayLike, bits: int = FULL_BITS) -> npt.NDArray[np.int64]:
    """Unwrap a sequence of wrapped counters (consecutive steps < 2**(bits-1))."""
    arr = np.asarray(values, dtype=np.int64)
    if arr.size == 0:
        return arr
    modulo = np.int64(1 << bits)
    steps = np.diff(arr)
    steps = (steps + modulo // 2) % modulo - modulo // 2
    out = np.empty_like(arr)
    out[0] = arr[0]
    np.cumsum(steps, out=out[1:])
    out[1:] += arr[0]
    return out


def place_low_bits(
    low: npt.ArrayLike, reference: npt.ArrayLike, bits: npt.ArrayLike = LOW_BITS
) -> npt.NDArray[np.int64]:
    """Full times congruent to ``low`` modulo 2**bits nearest to ``reference``.

    ``reference`` is a full (unwrapped) time close to the sample, e.g. the
    latest full DriveTime seen before it; it must be within 2**(bits-1) us.
    ``bits`` may differ per sample (an array, e.g. frames of several messages).
    """
    lo = np.asarray(low, dtype=np.int64)
    ref = np.asarray(reference, dtype=np.int64)
    modulo = np.left_shift(np.int64(1), np.asarray(bits, dtype=np.int64))
    delta = (lo - ref) % modulo
    delta = np.where(delta >= modulo // 2, delta - modulo, delta)
    return ref + delta


def place_low_bits_scalar(low: int, reference: int, bits: int = LOW_BITS) -> int:
    modulo = 1 << bits
    delta = (low - reference) % modulo
    if delta >= modulo // 2:
        delta -= modulo
    return reference + delta


def extend_u32(value: int, reference: int) -> int:
    """Full drive time of a uint32 ``value`` nearest to an earlier full ``reference``."""
    return place_low_bits_scalar(value, reference, FULL_BITS)
