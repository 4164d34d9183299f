"""E2E classification of recorded frames, per direction (rx = from the drive).

The same rules as :class:`drivers.codec.Receiver` (ID, length, CRC, then the
rolling counter per stream, via :class:`drivers.e2e.CounterTracker`), in three
forms: one frame at a time, a batch in arrival order with numpy keeping the
counter state between batches (the recorder's sink), and a whole recording at
once (the reader). Error frames and remote frames carry no E2E-protected data and are
left out of the counts. Counter streams are kept per (direction, ID).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from drivers.codec import Codec
from drivers.e2e import (
    COUNTER_MODULO,
    CRC8_XOR_OUT,
    MAX_DELTA,
    ROW_CHECKS,
    CounterTracker,
    FrameCheck,
    FrameStats,
    check_counter_rows,
    crc8,
    crc8_rows,
)

DIRECTIONS = ("rx", "tx")
CHECKS: tuple[FrameCheck, ...] = tuple(FrameCheck)
CHECK_CODE: dict[FrameCheck, int] = {c: i for i, c in enumerate(CHECKS)}
_STAT_KEY = {
    FrameCheck.OK: "ok", FrameCheck.LOST_BEFORE: "ok", FrameCheck.REPEATED: "repeated",
    FrameCheck.OUT_OF_ORDER: "out_of_order", FrameCheck.BAD_CRC: "bad_crc",
    FrameCheck.WRONG_LENGTH: "wrong_length", FrameCheck.UNKNOWN_ID: "unknown_id",
}
_EXT_KEY = 1 << 32  # offsets extended IDs in the per-ID keys
USABLE_CODES = (CHECK_CODE[FrameCheck.OK], CHECK_CODE[FrameCheck.LOST_BEFORE])
SKIPPED = -1  # code of frames that are not classified (error and remote frames)
_ROW_TO_CHECK = np.array([CHECK_CODE[c] for c in ROW_CHECKS], dtype=np.int8)
_OK_CODE = CHECK_CODE[FrameCheck.OK]
_LOST_CODE = CHECK_CODE[FrameCheck.LOST_BEFORE]
# the CRC-8 lookup table, read off drivers.e2e.crc8 itself: with s0 the state after the
# data ID of frame 0, crc8(0, [b]) = T[s0 ^ b] ^ XOR_OUT
_S0 = crc8(0, b"") ^ CRC8_XOR_OUT
_CRC_TABLE = np.array([crc8(0, bytes([x ^ _S0])) ^ CRC8_XOR_OUT for x in range(256)],
                      dtype=np.uint8)


def id_label(frame_id: int, is_extended: bool) -> str:
    """Name under which frames of an ID outside the DBC are counted."""
    return f"0x{frame_id:08X}x" if is_extended else f"0x{frame_id:03X}"


def new_stats() -> dict[str, FrameStats]:
    return {d: FrameStats() for d in DIRECTIONS}


def count(stats: FrameStats, name: str, check: FrameCheck, lost: int, times: int = 1) -> None:
    """Add ``times`` frames with outcome ``check`` (and ``lost`` lost frames) to ``stats``."""
    key = _STAT_KEY[check]
    per = stats.per_message.setdefault(name, {})
    setattr(stats, key, getattr(stats, key) + times)
    per[key] = per.get(key, 0) + times
    if lost:
        stats.lost += lost
        per["lost"] = per.get("lost", 0) + lost


def stats_metadata(stats: dict[str, FrameStats]) -> dict[str, str]:
    """Flatten per-direction stats into an MCAP metadata map (string values)."""
    out: dict[str, str] = {}
    for direction, s in stats.items():
        for key, value in s.as_dict().items():
            out[f"{direction}.{key}"] = str(value)
        for name, per in sorted(s.per_message.items()):
            for key, value in sorted(per.items()):
                out[f"{direction}.{name}.{key}"] = str(value)
    return out


class FrameClassifier:
    """Classifies frames (one at a time, or a batch in arrival order) and keeps the stats."""

    def __init__(self, codec: Codec) -> None:
        self._length: dict[int, int] = {}
        self._name: dict[int, str] = {}
        for name in codec.message_names:
            msg = codec.message(name)
            self._length[int(msg.frame_id)] = int(msg.length)
            self._name[int(msg.frame_id)] = name
        self._trackers: dict[tuple[bool, int], CounterTracker] = {}
        self._stats = new_stats()
        known = sorted(self._length)  # for the numpy path: sorted IDs and their constants
        self._ids = np.array(known or [-1], dtype=np.int64)
        self._sorted_names = [self._name[i] for i in known]
        # counts of the numpy path not yet in _stats: (message, direction, outcome), lost
        self._tally = np.zeros(len(self._sorted_names) * 2 * len(CHECKS), dtype=np.int64)
        self._lost_tally = np.zeros(len(self._sorted_names) * 2, dtype=np.int64)
        self._pending = False
        self._lengths = np.array([self._length[i] for i in known] or [-1], dtype=np.int64)
        self._crc_init = np.array([crc8(i, b"") ^ CRC8_XOR_OUT for i in known] or [0],
                                  dtype=np.uint8)

    def classify(self, is_rx: bool, frame_id: int, is_extended: bool,
                 data: bytes) -> tuple[FrameCheck, int]:
        length = None if is_extended else self._length.get(frame_id)
        stats = self.stats["rx" if is_rx else "tx"]
        if length is None:
            count(stats, id_label(frame_id, is_extended), FrameCheck.UNKNOWN_ID, 0)
            return FrameCheck.UNKNOWN_ID, 0
        name = self._name[frame_id]
        if len(data) != length:
            check, lost = FrameCheck.WRONG_LENGTH, 0
        elif data[0] != crc8(frame_id, data[1:]):
            check, lost = FrameCheck.BAD_CRC, 0
        else:
            key = (is_rx, frame_id)
            tracker = self._trackers.get(key)
            if tracker is None:
                tracker = self._trackers[key] = CounterTracker()
            check, lost = tracker.check(data[1] & 0x0F)
        count(stats, name, check, lost)
        return check, lost

    def classify_frames(self, frame_id: npt.NDArray[Any], extended: npt.NDArray[np.bool_],
                        rx: npt.NDArray[np.bool_], skip: npt.NDArray[np.bool_],
                        length: npt.NDArray[Any], first_bytes: npt.NDArray[np.uint8],
                        payload: npt.NDArray[np.uint8],
                        long_payloads: Mapping[int, bytes]
                        ) -> tuple[npt.NDArray[np.int8], npt.NDArray[np.int64]]:
        """:meth:`classify` of many frames in arrival order, with numpy (the sink's path).

        ``payload`` is ``(n, 8)`` zero padded; a frame longer than 8 bytes has its data in
        ``long_payloads`` (by index) and ``first_bytes`` holds bytes 0 and 1 of every
        frame. Outcomes, counter state and stats are identical to classifying the frames
        one by one. Returns per frame the code (index into :data:`CHECKS`,
        :data:`SKIPPED` where ``skip``) and the lost count.
        """
        n = int(frame_id.shape[0])
        ids = frame_id.astype(np.int64)
        codes = np.full(n, CHECK_CODE[FrameCheck.UNKNOWN_ID], dtype=np.int8)
        codes[skip] = SKIPPED
        lost = np.zeros(n, dtype=np.int64)
        if n == 0:
            return codes, lost
        pos = np.minimum(np.searchsorted(self._ids, ids), self._ids.shape[0] - 1)
        named = (self._ids[pos] == ids) & ~extended  # counted under the message's name
        known = named & ~skip
        right = known & (length == self._lengths[pos])
        codes[known & ~right] = CHECK_CODE[FrameCheck.WRONG_LENGTH]
        idx = right.nonzero()[0]
        if idx.size:
            good = self._crc_ok(idx, pos[idx], length[idx], first_bytes[idx, 0], payload,
                                ids, long_payloads)
            codes[idx[~good]] = CHECK_CODE[FrameCheck.BAD_CRC]
            self._check_counters(idx[good], rx, ids, first_bytes, codes, lost)
        self._count_named(pos[known], rx[known], codes[known], lost[known])
        others = ~named & ~skip
        if others.any():  # IDs outside the DBC and extended frames: rare
            sel = others.nonzero()[0]
            self._count_batch(ids[sel], extended[sel], rx[sel], codes[sel], lost[sel])
        return codes, lost

    def _count_named(self, pos: npt.NDArray[np.intp], rx: npt.NDArray[np.bool_],
                     codes: npt.NDArray[np.int8], lost: npt.NDArray[np.int64]) -> None:
        """Count classified frames of DBC messages (``pos`` into the sorted IDs): one
        ``bincount`` over (message, direction, outcome) into a pending tally that
        :attr:`stats` folds into the :class:`FrameStats` when read."""
        if pos.size == 0:
            return
        stream = pos * 2 + rx
        self._tally += np.bincount(stream * len(CHECKS) + codes, minlength=self._tally.size)
        if lost.any():
            self._lost_tally += np.bincount(stream, weights=lost,
                                            minlength=self._lost_tally.size).astype(np.int64)
        self._pending = True

    @property
    def stats(self) -> dict[str, FrameStats]:
        """The counts per direction ("rx" from the drive, "tx" from the bench)."""
        if self._pending:
            self._pending = False
            width = 2 * len(CHECKS)
            tally, self._tally = self._tally, np.zeros_like(self._tally)
            lost, self._lost_tally = self._lost_tally, np.zeros_like(self._lost_tally)
            for key in tally.nonzero()[0].tolist():
                message, rest = divmod(key, width)
                direction, code = divmod(rest, len(CHECKS))
                count(self._stats["rx" if direction else "tx"], self._sorted_names[message],
                      CHECKS[code], 0, int(tally[key]))
            for key in lost.nonzero()[0].tolist():
                message, direction = divmod(key, 2)
                count_lost(self._stats["rx" if direction else "tx"],
                           self._sorted_names[message], int(lost[key]))
        return self._stats

    def _crc_ok(self, idx: npt.NDArray[np.intp], pos: npt.NDArray[np.intp],
                length: npt.NDArray[Any], crc_byte: npt.NDArray[np.uint8],
                payload: npt.NDArray[np.uint8], ids: npt.NDArray[np.int64],
                long_payloads: Mapping[int, bytes]) -> npt.NDArray[np.bool_]:
        """CRC check of frames ``idx`` (known IDs, right length): bytes 1..length-1 from
        the state after each frame's data ID (one table lookup per column)."""
        crc = self._crc_init[pos]
        rows = payload[idx]
        for col in range(1, rows.shape[1]):
            crc = np.where(col < length, _CRC_TABLE[crc ^ rows[:, col]], crc)
        good = (crc ^ np.uint8(CRC8_XOR_OUT)) == crc_byte
        if long_payloads:  # CAN FD lengths: the scalar CRC from the kept payload
            for k in (length > rows.shape[1]).nonzero()[0].tolist():
                data = long_payloads[int(idx[k])]
                good[k] = data[0] == crc8(int(ids[idx[k]]), data[1:])
        return good

    def _check_counters(self, good: npt.NDArray[np.intp], rx: npt.NDArray[np.bool_],
                        ids: npt.NDArray[np.int64], first_bytes: npt.NDArray[np.uint8],
                        codes: npt.NDArray[np.int8], lost: npt.NDArray[np.int64]) -> None:
        """Counter outcomes of the CRC-good frames ``good``, per (direction, ID) stream.

        A stream whose every counter step (from the tracker's last accepted counter)
        is 1..MAX_DELTA is accepted in one numpy step; any other stream goes through
        :func:`drivers.e2e.check_counter_rows`, which is exact.
        """
        if good.size == 0:
            return
        keys = ids[good] + rx[good].astype(np.int64) * _EXT_KEY
        order = np.argsort(keys, kind="stable")
        members = good[order]
        sorted_keys = keys[order]
        counters = (first_bytes[members, 1] & 0x0F).astype(np.int64)
        heads = np.concatenate([[True], sorted_keys[1:] != sorted_keys[:-1]]).nonzero()[0]
        tails = np.append(heads[1:], members.shape[0])
        previous = np.empty_like(counters)
        previous[1:] = counters[:-1]
        trackers: list[CounterTracker] = []
        for head, key in zip(heads.tolist(), sorted_keys[heads].tolist(), strict=True):
            tracker_key = (key >= _EXT_KEY, key % _EXT_KEY)
            tracker = self._trackers.get(tracker_key)
            if tracker is None:
                tracker = self._trackers[tracker_key] = CounterTracker()
            trackers.append(tracker)
            if tracker.last is None:  # a new stream: its first frame is accepted
                previous[head] = counters[head] - 1
            else:
                previous[head] = tracker.last
        delta = (counters - previous) % COUNTER_MODULO
        in_step = (delta >= 1) & (delta <= MAX_DELTA)
        broken = np.add.reduceat(~in_step, heads)
        row_codes = np.where(delta > 1, _LOST_CODE, _OK_CODE).astype(np.int8)
        row_lost = delta - 1
        for tracker, head, tail, bad in zip(trackers, heads.tolist(), tails.tolist(),
                                            broken.tolist(), strict=True):
            if bad:  # a repeat, a step back or a resync: the exact sequential rules
                part_codes, part_lost = check_counter_rows(tracker, counters[head:tail])
                row_codes[head:tail] = _ROW_TO_CHECK[part_codes]
                row_lost[head:tail] = part_lost
            else:
                tracker.last = int(counters[tail - 1])
                tracker.candidate = None
        codes[members] = row_codes
        lost[members] = row_lost

    def _count_batch(self, ids: npt.NDArray[np.int64], ext: npt.NDArray[np.bool_],
                     rx: npt.NDArray[np.bool_], codes: npt.NDArray[np.int8],
                     lost: npt.NDArray[np.int64]) -> None:
        counted = codes != SKIPPED
        keys = ids + ext.astype(np.int64) * _EXT_KEY
        for direction, rx_flag in (("rx", True), ("tx", False)):
            d_sel = counted & (rx == rx_flag)
            if not d_sel.any():
                continue
            target = self.stats[direction]
            for key in np.unique(keys[d_sel]).tolist():
                sel = d_sel & (keys == key)
                fid, extended = key % _EXT_KEY, key >= _EXT_KEY
                name = self._name.get(fid) if not extended else None
                label = name if name is not None else id_label(fid, extended)
                tally = np.bincount(codes[sel], minlength=len(CHECKS))
                for code, times in enumerate(tally.tolist()):
                    if times:
                        count(target, label, CHECKS[code], 0, times)
                total_lost = int(lost[sel].sum())
                if total_lost:
                    count_lost(target, label, total_lost)


def classify_counters(counters: npt.NDArray[Any]) -> tuple[npt.NDArray[np.int8],
                                                             npt.NDArray[np.int64]]:
    """Counter outcome codes and lost counts of one stream of CRC-good frames, in order.

    Exact: when every step is 1..MAX_DELTA (the normal case) each frame is
    accepted, so the vectorised answer equals the sequential one; otherwise
    the stream is run through :class:`CounterTracker` frame by frame.
    """
    n = counters.shape[0]
    codes = np.full(n, CHECK_CODE[FrameCheck.OK], dtype=np.int8)
    lost = np.zeros(n, dtype=np.int64)
    if n < 2:
        return codes, lost
    c = counters.astype(np.int64)
    delta = (c[1:] - c[:-1]) % 16
    if bool(np.all((delta >= 1) & (delta <= 7))):
        codes[1:][delta > 1] = CHECK_CODE[FrameCheck.LOST_BEFORE]
        lost[1:] = delta - 1
        return codes, lost
    tracker = CounterTracker()
    for i, value in enumerate(c.tolist()):
        check, n_lost = tracker.check(value)
        codes[i] = CHECK_CODE[check]
        lost[i] = n_lost
    return codes, lost


def classify_rows(
    codec: Codec,
    ids: npt.NDArray[np.int64],
    flags_ext: npt.NDArray[np.bool_],
    is_rx: npt.NDArray[np.bool_],
    lengths: npt.NDArray[np.int64],
    rows: npt.NDArray[np.uint8],
    skip: npt.NDArray[np.bool_],
) -> tuple[npt.NDArray[np.int8], npt.NDArray[np.int64], dict[str, FrameStats]]:
    """Classify all frames of a recording at once (reader side).

    Returns per-frame outcome codes (index into :data:`CHECKS`, -1 for skipped
    frames), lost-before counts, and the stats per direction.
    """
    n = ids.shape[0]
    codes = np.full(n, CHECK_CODE[FrameCheck.UNKNOWN_ID], dtype=np.int8)
    codes[skip] = -1
    lost = np.zeros(n, dtype=np.int64)
    for name in codec.message_names:
        msg = codec.message(name)
        fid, length = int(msg.frame_id), int(msg.length)
        sel = (ids == fid) & ~flags_ext & ~skip
        if not sel.any():
            continue
        codes[sel & (lengths != length)] = CHECK_CODE[FrameCheck.WRONG_LENGTH]
        idx = (sel & (lengths == length)).nonzero()[0]
        if idx.size == 0:
            continue
        sub = rows[idx, :length]
        good = sub[:, 0] == crc8_rows(fid, sub)
        codes[idx[~good]] = CHECK_CODE[FrameCheck.BAD_CRC]
        good_idx = idx[good]
        for rx_flag in (True, False):
            stream = good_idx[is_rx[good_idx] == rx_flag]
            if stream.size:
                s_codes, s_lost = classify_counters(rows[stream, 1] & 0x0F)
                codes[stream] = s_codes
                lost[stream] = s_lost
    stats = new_stats()
    known = np.zeros(n, dtype=bool)
    for direction, rx_flag in (("rx", True), ("tx", False)):
        d_sel = (is_rx == rx_flag) & (codes >= 0)
        if not d_sel.any():
            continue
        target = stats[direction]
        for name in codec.message_names:
            sel = d_sel & (ids == int(codec.message(name).frame_id)) & ~flags_ext
            if not sel.any():
                continue
            known |= sel
            tally = np.bincount(codes[sel], minlength=len(CHECKS))
            for code, times in enumerate(tally.tolist()):
                if times:
                    count(target, name, CHECKS[code], 0, times)
            total_lost = int(lost[sel].sum())
            if total_lost:
                count_lost(target, name, total_lost)
        rest = d_sel & ~known
        if rest.any():
            keys = ids[rest] + flags_ext[rest].astype(np.int64) * _EXT_KEY
            uniq, counts = np.unique(keys, return_counts=True)
            for key, times in zip(uniq.tolist(), counts.tolist(), strict=True):
                label = id_label(key % _EXT_KEY, key >= _EXT_KEY)
                count(target, label, FrameCheck.UNKNOWN_ID, 0, times)
    return codes, lost, stats


def count_lost(stats: FrameStats, name: str, lost: int) -> None:
    stats.lost += lost
    per = stats.per_message.setdefault(name, {})
    per["lost"] = per.get("lost", 0) + lost
