"""A faster ``add_message`` for the mcap library's Writer, writing identical bytes.

The mcap Writer spends ~25 us per message in Python (a Message dataclass, five
``struct.pack`` calls and a seek-back to patch the record length). The
recorder writes two messages per frame, so that alone would cap it near the
37,000 frames/s target. :class:`FastWriter` keeps everything else of the
library (chunking, compression, CRCs, indexes, summary) and appends each
message record with one ``struct.pack``; the message index is serialised in
one call. ``tests/bench/test_rec_mcap_fast.py`` checks the output is byte for
byte what the stock Writer produces. It touches the Writer's private chunk
builder and statistics, so pyproject pins ``mcap<2``.
"""

from __future__ import annotations

import struct
from array import array
from itertools import chain
from typing import Any

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_INDEX_HEAD = struct.Struct("<BQHI")


class _PackedMessageIndex(MessageIndex):
    """A MessageIndex whose records serialise in one call."""

    def write(self, stream: RecordBuilder) -> None:
        body = array("Q", chain.from_iterable(self.records))
        if body.itemsize != 8:  # pragma: no cover - platforms without 64-bit "Q"
            super().write(stream)
            return
        if array("H", [1]).tobytes() != b"\x01\x00":  # pragma: no cover - big-endian hosts
            body.byteswap()
        data = body.tobytes()
        stream.write(_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + len(data), self.channel_id,
                                      len(data)))
        stream.write(data)


class FastWriter(Writer):
    """:class:`mcap.writer.Writer` with a fast path for chunked messages."""

    def __init__(self, output: Any, chunk_size: int = 1024 * 1024, **kwargs: Any) -> None:
        super().__init__(output, chunk_size=chunk_size, **kwargs)
        self._chunk_limit = chunk_size
        self._builder = getattr(self, "_Writer__chunk_builder", None)
        self._stats = getattr(self, "_Writer__statistics", None)
        self._finalize = getattr(self, "_Writer__finalize_chunk", None)
        if self._builder is None or self._stats is None or self._finalize is None:
            raise RuntimeError("mcap Writer internals changed; FastWriter needs updating")

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        stats = self._stats
        cb = self._builder
        assert stats is not None and cb is not None and self._finalize is not None
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = _PackedMessageIndex(channel_id, [])
        buffer = cb.record_writer._buffer
        offset = buffer.tell()
        index.records.append((log_time, offset))
        cb.num_messages += 1
        buffer.write(_MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id,
                                        sequence, log_time, publish_time))
        buffer.write(data)
        if buffer.tell() > self._chunk_limit:
            self._finalize()

    def add_messages(self, records: list[tuple[int, int, bytes, int, int]]) -> None:
        """:meth:`add_message` of many ``(channel_id, log_time, data, publish_time,
        sequence)`` records, in order: the same bytes, with one buffer write per run."""
        stats = self._stats
        cb = self._builder
        assert stats is not None and cb is not None and self._finalize is not None
        start = 0
        while start < len(records):
            buffer = cb.record_writer._buffer
            offset = buffer.tell()
            room = self._chunk_limit - offset
            parts: list[bytes] = []
            end = start
            indices = cb.message_indices
            head = _MESSAGE_HEAD.pack
            for channel_id, log_time, data, publish_time, sequence in records[start:]:
                index = indices.get(channel_id)
                if index is None:
                    index = indices[channel_id] = _PackedMessageIndex(channel_id, [])
                index.records.append((log_time, offset))
                record = head(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence,
                              log_time, publish_time) + data
                parts.append(record)
                offset += len(record)
                room -= len(record)
                stats.channel_message_counts[channel_id] += 1
                end += 1
                if room < 0:  # add_message finalizes the chunk right after this one
                    break
            times = [r[1] for r in records[start:end]]
            low, high = min(times), max(times)
            if stats.message_count == 0 or low < stats.message_start_time:
                stats.message_start_time = low
            if high > stats.message_end_time:
                stats.message_end_time = high
            stats.message_count += end - start
            if cb.num_messages == 0 or low < cb.message_start_time:
                cb.message_start_time = low
            if high > cb.message_end_time:
                cb.message_end_time = high
            cb.num_messages += end - start
            buffer.write(b"".join(parts))
            if room < 0:
                self._finalize()
            start = end
