"""Frames in arrival order as numpy arrays: what the recorder hands to its sink.

:func:`frame_batch_from_messages` is the part of recording that stays in the
bench's process (under its GIL, next to the drive client), so it reads each
``can.Message`` attribute in one C-level pass (``map`` + ``operator.attrgetter``
into ``np.fromiter``) and does the rest with numpy. :class:`FrameBatch` has a
compact binary form (:meth:`FrameBatch.to_bytes` / :meth:`FrameBatch.from_bytes`:
the arrays' bytes behind a small header, no pickled objects) so it can cross a
process boundary cheaply.

Binary form, little-endian::

    magic b"FBT1" | u32 n | u32 n_long | u64 long_bytes
    | i64 log_ns[n] | u32 frame_id[n] | u8 flags[n] | u8 dlc[n] | u16 length[n]
    | u8 payload[n][8] | i64 long_index[n_long] | long payloads (concatenated)
"""

from __future__ import annotations

import struct
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from operator import attrgetter
from typing import Any

import can
import numpy as np
import numpy.typing as npt

from bench.errors import RecordingError
from bench.recording import schemas

ROW_BYTES = 8  # classic CAN payload; longer (CAN FD) payloads are kept aside
# What a frame ID or DLC that cannot be a CAN value's is recorded as (python-can does not
# check them: a socketcand peer sending ``< send -1 0 >`` gives arbitration_id -1). No CAN
# frame has this ID (29 bits at most), so it is counted as an unknown ID, never decoded.
OUT_OF_RANGE_ID = 0xFFFFFFFF
OUT_OF_RANGE_DLC = 0xFF
_MAGIC = b"FBT1"
_HEAD = struct.Struct("<4sIIQ")
_PER_FRAME = 8 + 4 + 1 + 1 + 2 + ROW_BYTES  # bytes per frame in the binary form
# (attribute, flag bit) of the flags byte, as schemas.pack_flags packs them
_FLAG_ATTRIBUTES = (
    ("is_extended_id", schemas.FLAG_EXTENDED), ("is_rx", schemas.FLAG_RX),
    ("is_remote_frame", schemas.FLAG_REMOTE), ("is_error_frame", schemas.FLAG_ERROR),
    ("is_fd", schemas.FLAG_FD), ("bitrate_switch", schemas.FLAG_BRS),
    ("error_state_indicator", schemas.FLAG_ESI),
)
_FLAG_GETTERS = tuple((attrgetter(name), np.uint8(bit)) for name, bit in _FLAG_ATTRIBUTES)
_GET_TIMESTAMP = attrgetter("timestamp")
_GET_ID = attrgetter("arbitration_id")
_GET_DLC = attrgetter("dlc")
_GET_DATA = attrgetter("data")


@dataclass(frozen=True, eq=False)
class FrameBatch:
    """``n`` CAN frames in arrival order.

    ``payload`` holds each frame's data zero padded to 8 bytes when ``length <= 8``;
    a longer (CAN FD) payload is in ``long_payloads`` under the frame's index and its
    row is zeros. ``flags`` is :func:`bench.recording.schemas.pack_flags` of the frame
    (never :data:`~bench.recording.schemas.FLAG_DRIVE_TIME`: the sink adds that).
    """

    log_ns: npt.NDArray[np.int64]
    frame_id: npt.NDArray[np.uint32]
    flags: npt.NDArray[np.uint8]
    dlc: npt.NDArray[np.uint8]
    length: npt.NDArray[np.uint16]
    payload: npt.NDArray[np.uint8]
    long_payloads: Mapping[int, bytes] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.log_ns.shape[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, FrameBatch):
            return NotImplemented
        return (all(np.array_equal(a, b) for a, b in zip(self._arrays(), other._arrays(),
                                                          strict=True))
                and dict(self.long_payloads) == dict(other.long_payloads))

    def _arrays(self) -> tuple[npt.NDArray[Any], ...]:
        return (self.log_ns, self.frame_id, self.flags, self.dlc, self.length, self.payload)

    def data(self, index: int) -> bytes:
        """The payload of frame ``index`` as it was received."""
        long = self.long_payloads.get(index)
        if long is not None:
            return long
        return self.payload[index, :int(self.length[index])].tobytes()

    def slice(self, start: int, stop: int) -> FrameBatch:
        """Frames ``start:stop`` (views of the arrays)."""
        start, stop, _ = slice(start, stop).indices(len(self))
        stop = max(stop, start)
        long = {i - start: d for i, d in self.long_payloads.items() if start <= i < stop}
        return FrameBatch(self.log_ns[start:stop], self.frame_id[start:stop],
                          self.flags[start:stop], self.dlc[start:stop],
                          self.length[start:stop], self.payload[start:stop], long)

    def to_bytes(self) -> bytes:
        n = len(self)
        index = np.array(sorted(self.long_payloads), dtype="<i8")
        blob = b"".join(self.long_payloads[i] for i in index.tolist())
        return b"".join((
            _HEAD.pack(_MAGIC, n, index.size, len(blob)),
            self.log_ns.astype("<i8", copy=False).tobytes(),
            self.frame_id.astype("<u4", copy=False).tobytes(),
            self.flags.astype(np.uint8, copy=False).tobytes(),
            self.dlc.astype(np.uint8, copy=False).tobytes(),
            self.length.astype("<u2", copy=False).tobytes(),
            np.ascontiguousarray(self.payload, dtype=np.uint8).tobytes(),
            index.tobytes(), blob,
        ))

    @classmethod
    def from_bytes(cls, data: bytes | bytearray | memoryview) -> FrameBatch:
        """The batch :meth:`to_bytes` wrote; :class:`RecordingError` for anything else."""
        buf = memoryview(data).cast("B")
        if buf.nbytes < _HEAD.size:
            raise RecordingError(f"expected a frame batch of at least {_HEAD.size} bytes, "
                                 f"but got {buf.nbytes}")
        magic, n, n_long, long_bytes = _HEAD.unpack_from(buf)
        if magic != _MAGIC:
            raise RecordingError(f"expected a frame batch (magic {_MAGIC!r}), but got {magic!r}")
        size = _HEAD.size + n * _PER_FRAME + n_long * 8 + long_bytes
        if buf.nbytes != size:
            raise RecordingError(f"expected {size} bytes for a frame batch of {n} frames, "
                                 f"but got {buf.nbytes}")
        offset = _HEAD.size

        def take(dtype: str, count: int) -> npt.NDArray[Any]:
            nonlocal offset
            arr = np.frombuffer(buf, dtype=dtype, count=count, offset=offset)
            offset += arr.nbytes
            return arr.copy()  # writeable, independent of ``data``

        log_ns, frame_id = take("<i8", n), take("<u4", n)
        flags, dlc, length = take("u1", n), take("u1", n), take("<u2", n)
        payload = take("u1", n * ROW_BYTES).reshape(n, ROW_BYTES)
        index = take("<i8", n_long)
        if n_long and (int(index.min()) < 0 or int(index.max()) >= n
                       or bool(np.any(np.diff(index) <= 0))):
            raise RecordingError(f"expected distinct increasing frame indices below {n} for "
                                 f"the long payloads, but got {index.tolist()[:8]}")
        long_lengths = length[index].astype(np.int64)
        if bool(np.any(long_lengths <= ROW_BYTES)) or int(long_lengths.sum()) != long_bytes:
            raise RecordingError(f"expected long payloads of frames longer than {ROW_BYTES} "
                                 f"bytes totalling {long_bytes} bytes, but the lengths disagree")
        is_long = np.zeros(n, dtype=bool)
        is_long[index] = True
        if bool(np.any((length > ROW_BYTES) & ~is_long)):
            raise RecordingError(f"expected a long payload for every frame longer than "
                                 f"{ROW_BYTES} bytes, but some are missing")
        long: dict[int, bytes] = {}
        if n_long:
            ends = np.cumsum(long_lengths) + offset
            starts = ends - long_lengths
            for i, a, b in zip(index.tolist(), starts.tolist(), ends.tolist(), strict=True):
                long[i] = bytes(buf[a:b])
        return cls(log_ns, frame_id, flags, dlc, length, payload, long)


def _column(msgs: Sequence[can.Message], get: Any, dtype: Any, n: int,
            substitute: int) -> npt.NDArray[Any]:
    """One integer attribute of every message as ``dtype``; a value that does not fit
    (an ID of -1 or above 32 bits from a broken client, a DLC of 300, not a number at
    all) becomes ``substitute``, so one malformed frame never stops a recording."""
    try:
        return np.fromiter(map(get, msgs), dtype, n)
    except (OverflowError, TypeError, ValueError):  # rare: the slow path, frame by frame
        limit = int(np.iinfo(dtype).max)
        values = []
        for msg in msgs:
            value = get(msg)
            fits = isinstance(value, (int, np.integer)) and 0 <= int(value) <= limit
            values.append(int(value) if fits else substitute)
        return np.array(values, dtype=dtype)


def empty_frame_batch() -> FrameBatch:
    return FrameBatch(np.zeros(0, np.int64), np.zeros(0, np.uint32), np.zeros(0, np.uint8),
                      np.zeros(0, np.uint8), np.zeros(0, np.uint16),
                      np.zeros((0, ROW_BYTES), np.uint8), {})


def frame_batch_from_messages(msgs: Sequence[can.Message]) -> FrameBatch:
    """The frames of ``msgs`` (python-can messages) as a :class:`FrameBatch`.

    Log time is ``int(timestamp * 1e9)``, or the current time for frames without a
    usable timestamp (0 as the recorder always did, and negative or non-finite ones).
    """
    n = len(msgs)
    if n == 0:
        return empty_frame_batch()
    stamps = np.fromiter(map(_GET_TIMESTAMP, msgs), np.float64, n)
    # no usable host time (0, negative, NaN, inf): the time it is recorded, as for 0 before
    unstamped = ~(np.isfinite(stamps) & (stamps > 0))
    if unstamped.any():
        stamps[unstamped] = 0.0
    log_ns = (stamps * 1e9).astype(np.int64)  # truncates like int()
    if unstamped.any():
        log_ns[unstamped] = time.time_ns()
    frame_id = _column(msgs, _GET_ID, np.uint32, n, OUT_OF_RANGE_ID)
    dlc = _column(msgs, _GET_DLC, np.uint8, n, OUT_OF_RANGE_DLC)
    flags = np.zeros(n, dtype=np.uint8)
    for k, (get, bit) in enumerate(_FLAG_GETTERS):
        if k < 2 or any(map(get, msgs)):  # extended and rx vary; the rest are rarely set
            flags |= np.fromiter(map(get, msgs), np.bool_, n) * bit
    datas = list(map(_GET_DATA, msgs))
    length = np.fromiter(map(len, datas), np.uint16, n)
    blob = np.frombuffer(b"".join(datas), dtype=np.uint8)
    long: dict[int, bytes] = {}
    if blob.size == n * ROW_BYTES and bool(np.all(length == ROW_BYTES)):
        payload = blob.reshape(n, ROW_BYTES).copy()
    else:
        payload = np.zeros((n, ROW_BYTES), dtype=np.uint8)
        starts = np.cumsum(length, dtype=np.int64) - length
        short = length <= ROW_BYTES
        columns = np.arange(ROW_BYTES)
        valid = (columns < length[:, None]) & short[:, None]
        payload[valid] = blob[(starts[:, None] + columns)[valid]]
        for i in np.flatnonzero(~short).tolist():
            long[i] = bytes(datas[i])
    return FrameBatch(log_ns, frame_id, flags, dlc, length, payload, long)
