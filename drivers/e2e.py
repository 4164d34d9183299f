"""End-to-end protection of every frame: CRC-8 and rolling counter.

The scheme follows the idea of AUTOSAR E2E profile 1 (data ID + CRC + counter),
with these concrete choices (also stated in the DBC's comment):

* CRC: CRC-8/SAE-J1850, polynomial 0x1D, initial value 0xFF, final XOR 0xFF,
  no reflection (check value of ``b"123456789"`` is 0x4B).
* Coverage: the data ID (the 11-bit CAN identifier as two bytes, little-endian),
  then data bytes 1..DLC-1. Byte 0 holds the CRC.
* Counter: low nibble of byte 1, 0..15, incremented by one per transmitted frame
  of the same message, wrapping 15 -> 0.

A receiver classifies each frame by the counter delta to the last accepted frame
of the same identifier: 1 is in order, 2..``MAX_DELTA`` means ``delta - 1``
frames were lost (the frame itself is good), 0 is a repeat, anything larger is
taken as a frame from the past (out of order). After a long gap the counter
can land anywhere; two consecutive frames that follow each other but not the last
accepted one resynchronise the stream (the second is accepted as LOST_BEFORE, the
loss count then being a lower bound).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOR_OUT = 0xFF
COUNTER_MODULO = 16
MAX_DELTA = 7


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _make_table()
_TABLE_NP = np.array(_TABLE, dtype=np.uint8)


def crc8(frame_id: int, payload: bytes | bytearray | memoryview) -> int:
    """CRC-8/SAE-J1850 over the data ID (``frame_id``) and ``payload``.

    ``payload`` is the frame's data without the CRC byte (bytes 1..DLC-1).
    """
    crc = CRC8_INIT
    for byte in (frame_id & 0xFF, (frame_id >> 8) & 0xFF):
        crc = _TABLE[crc ^ byte]
    for byte in payload:
        crc = _TABLE[crc ^ byte]
    return crc ^ CRC8_XOR_OUT


def crc8_id_state(frame_id: int) -> int:
    """The CRC register after the data ID: :func:`crc8_payload` continues from it."""
    crc = CRC8_INIT
    for byte in (frame_id & 0xFF, (frame_id >> 8) & 0xFF):
        crc = _TABLE[crc ^ byte]
    return crc


def crc8_payload(id_state: int, payload: bytes | bytearray | memoryview) -> int:
    """:func:`crc8` of a frame from its :func:`crc8_id_state` (the data ID part done once)."""
    crc = id_state
    table = _TABLE
    for byte in payload:
        crc = table[crc ^ byte]
    return crc ^ CRC8_XOR_OUT


def _byte_position_tables(length: int) -> npt.NDArray[np.uint8]:
    """``T[j, b]``: what byte value ``b`` at payload position ``j`` adds to the CRC.

    The CRC register is linear over GF(2) in (initial state, payload), so for a fixed
    payload length ``crc8_payload(s, p) == crc8_payload(s, zeros) ^ XOR_j T[j, p[j]]``
    with ``T[j, b] = crc8_payload(0, b at j) ^ crc8_payload(0, zeros)``.
    """
    zeros = bytes(length)
    base = crc8_payload(0, zeros)
    table = np.zeros((length, 256), dtype=np.uint8)
    for j in range(length):
        for value in range(256):
            payload = bytearray(length)
            payload[j] = value
            table[j, value] = crc8_payload(0, payload) ^ base
    return table


_POSITION_TABLES: dict[int, npt.NDArray[np.uint8]] = {}
_POSITIONS: dict[int, npt.NDArray[np.intp]] = {}


def crc8_rows(frame_id: int, rows: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """Vectorised :func:`crc8` over frames stacked as rows ``(n, dlc)``; byte 0 is skipped.

    Uses the linearity of the CRC (see :func:`_byte_position_tables`): one table
    lookup for all bytes of all rows and one XOR reduction, not a pass per byte.
    """
    n, dlc = rows.shape[0], rows.shape[1]
    length = dlc - 1
    constant = crc8_payload(crc8_id_state(frame_id), bytes(max(length, 0)))
    if length <= 0 or n == 0:
        return np.full(n, constant, dtype=np.uint8)
    table = _POSITION_TABLES.get(length)
    if table is None:  # flat: entry 256 j + b is T[j, b]
        table = _POSITION_TABLES[length] = _byte_position_tables(length).reshape(-1)
        _POSITIONS[length] = np.arange(length, dtype=np.intp) * 256
    terms = table[_POSITIONS[length] + rows[:, 1:]]
    crc: npt.NDArray[np.uint8] = np.bitwise_xor.reduce(terms, axis=1) ^ np.uint8(constant)
    return crc


class FrameCheck(enum.Enum):
    """Outcome of checking one received frame."""

    OK = "ok"
    LOST_BEFORE = "lost_before"  # frame good, but frames before it were lost
    REPEATED = "repeated"
    OUT_OF_ORDER = "out_of_order"
    BAD_CRC = "bad_crc"
    WRONG_LENGTH = "wrong_length"
    UNKNOWN_ID = "unknown_id"

    @property
    def usable(self) -> bool:
        """True when the frame's values may be handed to the caller."""
        return self in (FrameCheck.OK, FrameCheck.LOST_BEFORE)


@dataclass
class FrameStats:
    """Counts of received frames by outcome (mutable: owned by one receiver)."""

    ok: int = 0
    lost: int = 0
    repeated: int = 0
    out_of_order: int = 0
    bad_crc: int = 0
    wrong_length: int = 0
    unknown_id: int = 0
    per_message: dict[str, dict[str, int]] = field(default_factory=dict)

    @property
    def errors(self) -> int:
        """Frames that were refused (not counting the lost ones, which never arrived)."""
        return (
            self.repeated + self.out_of_order + self.bad_crc + self.wrong_length + self.unknown_id
        )

    def as_dict(self) -> dict[str, int]:
        return {
            "ok": self.ok,
            "lost": self.lost,
            "repeated": self.repeated,
            "out_of_order": self.out_of_order,
            "bad_crc": self.bad_crc,
            "wrong_length": self.wrong_length,
            "unknown_id": self.unknown_id,
        }


class CounterTracker:
    """Classifies counters of one message stream; see the module docstring."""

    __slots__ = ("candidate", "last")

    def __init__(self) -> None:
        self.last: int | None = None
        self.candidate: int | None = None

    def check(self, counter: int) -> tuple[FrameCheck, int]:
        """Return the outcome and the number of frames lost before this one."""
        if self.last is None:
            self.last = counter
            return FrameCheck.OK, 0
        delta = (counter - self.last) % COUNTER_MODULO
        if delta == 1:
            self.last = counter
            self.candidate = None
            return FrameCheck.OK, 0
        if delta == 0:
            return FrameCheck.REPEATED, 0
        if delta <= MAX_DELTA:
            self.last = counter
            self.candidate = None
            return FrameCheck.LOST_BEFORE, delta - 1
        if self.candidate is not None and (counter - self.candidate) % COUNTER_MODULO == 1:
            lost = (self.candidate - self.last - 1) % COUNTER_MODULO
            self.last = counter
            self.candidate = None
            return FrameCheck.LOST_BEFORE, lost
        self.candidate = counter
        return FrameCheck.OUT_OF_ORDER, 0


# -- vectorised counter checks (many frames of one stream at once) -------------------------
ROW_CHECKS: tuple[FrameCheck, ...] = (
    FrameCheck.OK, FrameCheck.LOST_BEFORE, FrameCheck.REPEATED, FrameCheck.OUT_OF_ORDER,
)
_ROW_CODE = {check: code for code, check in enumerate(ROW_CHECKS)}


def check_counter_rows(
    tracker: CounterTracker, counters: npt.ArrayLike
) -> tuple[npt.NDArray[np.int8], npt.NDArray[np.int64]]:
    """:meth:`CounterTracker.check` over many frames of one stream, in arrival order.

    Returns ``(codes, lost)``: per frame the index of its outcome in :data:`ROW_CHECKS`
    and the frames lost before it; ``tracker`` ends in the state the scalar checks
    would leave it in. Runs of in-order frames (counter delta 1 from the last accepted
    frame) are accepted in one numpy step; each frame that breaks such a run goes
    through the scalar :meth:`CounterTracker.check`, so the outcomes are identical to
    checking the frames one at a time.
    """
    values = np.asarray(counters, dtype=np.int64) % COUNTER_MODULO
    n = int(values.shape[0])
    codes = np.zeros(n, dtype=np.int8)
    lost = np.zeros(n, dtype=np.int64)
    i = 0
    while i < n:
        if tracker.last is None:  # first frame of the stream: accepted as it is
            tracker.last = int(values[i])
            i += 1
            continue
        run = values[i:]
        previous = np.empty_like(run)
        previous[0] = tracker.last
        previous[1:] = run[:-1]
        broken = np.flatnonzero((run - previous) % COUNTER_MODULO != 1)
        end = i + (int(broken[0]) if broken.size else run.shape[0])
        if end > i:  # frames i..end-1 follow each other: all OK
            tracker.last = int(values[end - 1])
            tracker.candidate = None
        if end < n:
            check, count = tracker.check(int(values[end]))
            codes[end] = _ROW_CODE[check]
            lost[end] = count
        i = end + 1
    return codes, lost
