"""E2E classification of recorded frames, per direction (rx = from the drive).

The same rules as :class:`drivers.codec.Receiver` (ID, length, CRC, then the
rolling counter per stream, via :class:`drivers.e2e.CounterTracker`), in two
forms: one frame at a time for the recorder, and over numpy arrays for the
reader. Error frames and remote frames carry no E2E-protected data and are
left out of the counts. Counter streams are kept per (direction, ID).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from drivers.codec import Codec
from drivers.e2e import (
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
    """Classifies frames one at a time (recorder side) and keeps the stats."""

    def __init__(self, codec: Codec) -> None:
        self._length: dict[int, int] = {}
        self._name: dict[int, str] = {}
        for name in codec.message_names:
            msg = codec.message(name)
            self._length[int(msg.frame_id)] = int(msg.length)
            self._name[int(msg.frame_id)] = name
        self._trackers: dict[tuple[bool, int], CounterTracker] = {}
        self.stats = new_stats()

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

    def classify_batch(self, is_rx: list[bool], frame_ids: list[int], is_extended: list[bool],
                       datas: list[bytes], skip: list[bool]
                       ) -> tuple[npt.NDArray[np.int8], npt.NDArray[np.int64],
                                  dict[int, tuple[npt.NDArray[np.intp], npt.NDArray[np.uint8]]]]:
        """:meth:`classify` for many frames in arrival order, at once (the recorder's path).

        Outcomes, counter state and stats are identical to classifying them one by one.
        Returns per frame the code (index into :data:`CHECKS`, :data:`SKIPPED` where
        ``skip``) and the lost count, and per DBC frame ID the indices and ``(n, dlc)``
        rows of its standard frames of the right length, in arrival order (for decoding
        the usable ones).
        """
        n = len(frame_ids)
        ids = np.array(frame_ids, dtype=np.int64)
        ext = np.array(is_extended, dtype=bool)
        rx = np.array(is_rx, dtype=bool)
        skipped = np.array(skip, dtype=bool)
        lengths = np.fromiter((len(d) for d in datas), dtype=np.int64, count=n)
        codes = np.full(n, CHECK_CODE[FrameCheck.UNKNOWN_ID], dtype=np.int8)
        codes[skipped] = SKIPPED
        lost = np.zeros(n, dtype=np.int64)
        rows_by_id: dict[int, tuple[npt.NDArray[np.intp], npt.NDArray[np.uint8]]] = {}
        candidates = ~ext & ~skipped
        for fid in np.unique(ids[candidates]).tolist():
            length = self._length.get(fid)
            if length is None:
                continue
            sel = candidates & (ids == fid)
            codes[sel & (lengths != length)] = CHECK_CODE[FrameCheck.WRONG_LENGTH]
            idx = np.flatnonzero(sel & (lengths == length))
            if idx.size == 0:
                continue
            rows = np.frombuffer(b"".join([datas[i] for i in idx.tolist()]),
                                 dtype=np.uint8).reshape(-1, length)
            rows_by_id[fid] = (idx, rows)
            good = rows[:, 0] == crc8_rows(fid, rows)
            codes[idx[~good]] = CHECK_CODE[FrameCheck.BAD_CRC]
            for rx_flag in (True, False):
                stream = good & (rx[idx] == rx_flag)
                if not stream.any():
                    continue
                key = (rx_flag, fid)
                tracker = self._trackers.get(key)
                if tracker is None:
                    tracker = self._trackers[key] = CounterTracker()
                row_codes, row_lost = check_counter_rows(tracker, rows[stream, 1] & 0x0F)
                codes[idx[stream]] = _ROW_TO_CHECK[row_codes]
                lost[idx[stream]] = row_lost
        self._count_batch(ids, ext, rx, codes, lost)
        return codes, lost, rows_by_id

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
        idx = np.flatnonzero(sel & (lengths == length))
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
