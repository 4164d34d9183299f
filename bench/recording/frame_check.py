"""E2E classification of recorded frames, per direction (rx = from the drive).

The same rules as :class:`drivers.codec.Receiver` (ID, length, CRC, then the
rolling counter per stream, and for the drive's streams the plausibility rules), all of
them from drivers/ (:meth:`drivers.codec.Codec.check`, :mod:`drivers.e2e`: CRC, counter and
the counter classification, scalar and batch; :mod:`drivers.plausibility`); this module
only keeps the streams per direction and the counts. Two forms: one frame at a
time, and a batch in arrival order with numpy keeping the counter state between batches
(the recorder's sink; the reader classifies a whole recording as one batch). Error frames
and remote frames carry no E2E-protected data and are left out of the counts. Counter
streams are kept per (direction, ID).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from drivers.codec import Codec
from drivers.e2e import (
    CHECK_CODE,
    FRAME_CHECKS,
    LOST_STAT,
    SKIPPED,
    USABLE_CODES,
    CounterTracker,
    FrameCheck,
    FrameStats,
    check_counter_streams,
    counter_of,
    counters_of,
    crc8_id_states,
    crc8_mixed_rows,
)
from drivers.limits import CommandLimits
from drivers.plausibility import (
    NO_REASON,
    StreamChecker,
    StreamRule,
    count_reasons,
    stream_rules,
)

DIRECTIONS = ("rx", "tx")
CHECKS = FRAME_CHECKS  # the codes of every classification index this
_EXT_KEY = 1 << 32  # offsets extended IDs in the per-ID keys


def id_label(frame_id: int, is_extended: bool) -> str:
    """Name under which frames of an ID outside the DBC are counted."""
    return f"0x{frame_id:08X}x" if is_extended else f"0x{frame_id:03X}"


def new_stats() -> dict[str, FrameStats]:
    return {d: FrameStats() for d in DIRECTIONS}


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


def command_limits_of(run_metadata: Mapping[str, str]) -> CommandLimits:
    """The command limits a run was made with (its ``run`` metadata record, ``limits``:
    JSON written by bench/campaign_run.py); the nominal ones when it names none.

    Raises ValueError naming what is wrong with a ``limits`` entry that cannot be read.
    """
    text = run_metadata.get("limits")
    if not text:
        return CommandLimits()
    try:
        values = json.loads(text)
        return CommandLimits(**{str(k): float(v) for k, v in values.items()})
    except (ValueError, TypeError, AttributeError) as exc:
        raise ValueError(f"expected the run's command limits as a JSON object of numbers, "
                         f"but got {text[:80]!r} ({exc})") from None


class FrameClassifier:
    """Classifies frames (one at a time, or a batch in arrival order) and keeps the stats.

    With ``plausibility`` (:func:`drivers.plausibility.stream_rules`), CRC-good frames
    *from the drive* (rx) of those messages get the counter and plausibility checks together
    (:class:`drivers.plausibility.StreamChecker`, scalar and batch alike): a frame that
    breaks a rule is IMPLAUSIBLE, counted per message with its sub-reason.
    """

    def __init__(self, codec: Codec,
                 plausibility: Mapping[int, StreamRule] | None = None) -> None:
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
        self._crc_init = crc8_id_states(known or [0])
        self._codec = codec
        self._plausible = StreamChecker(plausibility or {})

    def set_plausibility(self, rules: Mapping[int, StreamRule]) -> None:
        """Check the drive's next frames with ``rules`` (e.g. the run's own command limits,
        once its metadata is known); the streams' state is kept."""
        self._plausible.rules = dict(rules)

    def classify(self, is_rx: bool, frame_id: int, is_extended: bool,
                 data: bytes) -> tuple[FrameCheck, int]:
        stats = self.stats["rx" if is_rx else "tx"]
        check = FrameCheck.UNKNOWN_ID if is_extended else self._codec.check(frame_id, data)
        if check is FrameCheck.UNKNOWN_ID:
            stats.add(id_label(frame_id, is_extended), check)
            return check, 0
        lost = 0
        if check is FrameCheck.OK and is_rx and self._plausible.has_rule(frame_id):
            signals = self._codec.decode(frame_id, data)
            check, lost, reason = self._plausible.check(frame_id, counter_of(data), signals)
            if reason is not None:
                stats.add_reason(self._name[frame_id], reason.key, 1)
        elif check is FrameCheck.OK:
            key = (is_rx, frame_id)
            tracker = self._trackers.get(key)
            if tracker is None:
                tracker = self._trackers[key] = CounterTracker()
            check, lost = tracker.check(counter_of(data))
        stats.add(self._name[frame_id], check, 1, lost)
        return check, lost

    def classify_frames(self, frame_id: npt.NDArray[Any], extended: npt.NDArray[np.bool_],
                        rx: npt.NDArray[np.bool_], skip: npt.NDArray[np.bool_],
                        length: npt.NDArray[Any], first_bytes: npt.NDArray[np.uint8],
                        payload: npt.NDArray[np.uint8],
                        long_payloads: Mapping[int, bytes]
                        ) -> tuple[npt.NDArray[np.int8], npt.NDArray[np.int64],
                                   npt.NDArray[np.int64]]:
        """:meth:`classify` of many frames in arrival order, with numpy (the sink's path).

        ``payload`` is ``(n, 8)`` zero padded; a frame longer than 8 bytes has its data in
        ``long_payloads`` (by index) and ``first_bytes`` holds bytes 0 and 1 of every
        frame. Outcomes, counter state and stats are identical to classifying the frames
        one by one. Returns per frame the code (index into :data:`CHECKS`,
        :data:`SKIPPED` where ``skip``), the lost count and the
        :class:`drivers.plausibility.Implausible` code of IMPLAUSIBLE frames
        (:data:`drivers.plausibility.NO_REASON` for the others).
        """
        n = int(frame_id.shape[0])
        ids = frame_id.astype(np.int64)
        codes = np.full(n, CHECK_CODE[FrameCheck.UNKNOWN_ID], dtype=np.int8)
        codes[skip] = SKIPPED
        lost = np.zeros(n, dtype=np.int64)
        reasons = np.full(n, NO_REASON, dtype=np.int64)
        if n == 0:
            return codes, lost, reasons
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
            checked = idx[good]
            if self._plausible.rules:
                checked = self._check_plausible(checked, rx, ids, first_bytes, payload, codes,
                                                lost, reasons)
            self._check_counters(checked, rx, ids, first_bytes, codes, lost)
        self._count_named(pos[known], rx[known], codes[known], lost[known])
        others = ~named & ~skip
        if others.any():  # IDs outside the DBC and extended frames: rare
            sel = others.nonzero()[0]
            self._count_batch(ids[sel], extended[sel], rx[sel], codes[sel], lost[sel])
        return codes, lost, reasons

    def _check_plausible(self, good: npt.NDArray[np.intp], rx: npt.NDArray[np.bool_],
                         ids: npt.NDArray[np.int64], first_bytes: npt.NDArray[np.uint8],
                         payload: npt.NDArray[np.uint8], codes: npt.NDArray[np.int8],
                         lost: npt.NDArray[np.int64], reasons: npt.NDArray[np.int64]
                         ) -> npt.NDArray[np.intp]:
        """Counter and plausibility outcomes of the CRC-good frames from the drive whose
        message has a rule (per stream, in arrival order, with
        :meth:`drivers.plausibility.StreamChecker.check_rows`); returns the frames of
        ``good`` left for the counter checks alone."""
        rest = np.ones(good.shape[0], dtype=bool)
        stats = self._stats["rx"]
        for frame_id in self._plausible.rules:
            name = self._name.get(frame_id)
            if name is None:
                continue
            mine = rx[good] & (ids[good] == frame_id)
            if not mine.any():
                continue
            rest &= ~mine
            members = good[mine]
            columns, _ = self._codec.decode_rows(name, payload[members, : self._length[frame_id]])
            checked = self._plausible.check_rows(frame_id, counters_of(first_bytes[members, 1]),
                                                 columns)
            codes[members] = checked.codes
            lost[members] = checked.lost
            reasons[members] = checked.reasons
            count_reasons(stats, name, checked.reasons)
        return good[rest]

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
                self._stats["rx" if direction else "tx"].add(
                    self._sorted_names[message], CHECKS[code], int(tally[key]))
            for key in lost.nonzero()[0].tolist():
                message, direction = divmod(key, 2)
                self._stats["rx" if direction else "tx"].add_count(
                    self._sorted_names[message], LOST_STAT, int(lost[key]))
        return self._stats

    def _crc_ok(self, idx: npt.NDArray[np.intp], pos: npt.NDArray[np.intp],
                length: npt.NDArray[Any], crc_byte: npt.NDArray[np.uint8],
                payload: npt.NDArray[np.uint8], ids: npt.NDArray[np.int64],
                long_payloads: Mapping[int, bytes]) -> npt.NDArray[np.bool_]:
        """CRC check of frames ``idx`` (known IDs, right length): bytes 1..length-1 from
        the state after each frame's data ID (one table lookup per column)."""
        rows = payload[idx]
        good = crc8_mixed_rows(self._crc_init[pos], rows, length) == crc_byte
        if long_payloads:  # CAN FD lengths: the scalar CRC from the kept payload
            for k in (length > rows.shape[1]).nonzero()[0].tolist():
                data = long_payloads[int(idx[k])]
                good[k] = self._codec.check(int(ids[idx[k]]), data) is not FrameCheck.BAD_CRC
        return good

    def _check_counters(self, good: npt.NDArray[np.intp], rx: npt.NDArray[np.bool_],
                        ids: npt.NDArray[np.int64], first_bytes: npt.NDArray[np.uint8],
                        codes: npt.NDArray[np.int8], lost: npt.NDArray[np.int64]) -> None:
        """Counter outcomes of the CRC-good frames ``good``, per (direction, ID) stream.

        The streams are grouped with one stable sort and classified together by
        :func:`drivers.e2e.check_counter_streams`.
        """
        if good.size == 0:
            return
        keys = ids[good] + rx[good].astype(np.int64) * _EXT_KEY
        order = np.argsort(keys, kind="stable")
        members = good[order]
        sorted_keys = keys[order]
        heads = np.concatenate([[True], sorted_keys[1:] != sorted_keys[:-1]]).nonzero()[0]
        trackers: list[CounterTracker] = []
        for key in sorted_keys[heads].tolist():
            tracker_key = (key >= _EXT_KEY, key % _EXT_KEY)
            tracker = self._trackers.get(tracker_key)
            if tracker is None:
                tracker = self._trackers[tracker_key] = CounterTracker()
            trackers.append(tracker)
        row_codes, row_lost = check_counter_streams(trackers, heads,
                                                    counters_of(first_bytes[members, 1]))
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
                    target.add(label, CHECKS[code], times)
                target.add_count(label, LOST_STAT, int(lost[sel].sum()))


def first_two_bytes(payload: npt.NDArray[np.uint8],
                    long_payloads: Mapping[int, bytes]) -> npt.NDArray[np.uint8]:
    """Bytes 0 and 1 (CRC and counter) of every frame: ``payload`` ``(n, 8)`` zero padded,
    frames longer than 8 bytes in ``long_payloads`` (by index)."""
    first = payload[:, :2]
    if long_payloads:
        first = first.copy()
        for i, data in long_payloads.items():
            first[i] = np.frombuffer(data[:2], dtype=np.uint8)
    return first


def classify_recorded(codec: Codec, frame_id: npt.NDArray[np.int64],
                      extended: npt.NDArray[np.bool_], rx: npt.NDArray[np.bool_],
                      skip: npt.NDArray[np.bool_], length: npt.NDArray[np.int64],
                      payload: npt.NDArray[np.uint8], long_payloads: Mapping[int, bytes],
                      limits: CommandLimits | None = None
                      ) -> tuple[npt.NDArray[np.int8], npt.NDArray[np.int64],
                                 dict[str, FrameStats], npt.NDArray[np.int64]]:
    """Classify all frames of a recording at once (the reader): the recorder's
    :meth:`FrameClassifier.classify_frames` over the whole file, with the plausibility
    rules of the run's ``limits``, so both count alike.

    Returns per-frame outcome codes (index into :data:`CHECKS`, :data:`SKIPPED` for
    error and remote frames), lost-before counts, the stats per direction, and per frame
    the :class:`drivers.plausibility.Implausible` code of IMPLAUSIBLE frames
    (:data:`drivers.plausibility.NO_REASON` for the others).
    """
    classifier = FrameClassifier(codec, stream_rules(codec, limits))
    codes, lost, reasons = classifier.classify_frames(
        frame_id, extended, rx, skip, length, first_two_bytes(payload, long_payloads),
        payload, long_payloads)
    return codes, lost, classifier.stats, reasons


__all__ = ["CHECKS", "CHECK_CODE", "DIRECTIONS", "SKIPPED", "USABLE_CODES", "FrameClassifier",
           "classify_recorded", "command_limits_of", "first_two_bytes", "id_label", "new_stats",
           "stats_metadata"]
