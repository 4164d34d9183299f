"""Faster message writing for the mcap library's Writer, with identical bytes.

The mcap Writer spends ~25 us per message in Python (a Message dataclass, five
``struct.pack`` calls and a seek-back to patch the record length). The
recorder writes two messages per frame, so that alone would cap it near the
37,000 frames/s target. :class:`FastWriter` keeps everything else of the
library (chunking, compression, CRCs, indexes, summary) and writes message
records in blocks: :func:`message_headers` packs the fixed part of many records
with one numpy structured array (``.view("V31").tolist()`` gives each header's
bytes), the bytes of a block are one ``b"".join`` of headers and bodies (a memcpy
per piece, no Python arithmetic per record), and :meth:`FastWriter.add_block`
appends a :class:`MessageBlock` to the open chunk with its statistics and
message-index entries as arrays (the index of a chunk is split by channel once,
when the chunk is written). :func:`add_block` writes a block through the stock
Writer's ``add_message`` instead (another mcap release).
``tests/bench/test_rec_mcap_fast.py`` checks the output is byte for byte what
the stock Writer produces for the same messages. It touches the Writer's private
chunk builder and statistics, so pyproject pins ``mcap<2``.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_INDEX_HEAD = struct.Struct("<BQHI")
# the fixed part of a message record, as the numpy dtype of one packed header
MESSAGE_HEADER = np.dtype([("opcode", "u1"), ("length", "<u8"), ("channel", "<u2"),
                           ("sequence", "<u4"), ("log_time", "<u8"), ("publish_time", "<u8")])
HEADER_SIZE = MESSAGE_HEADER.itemsize  # 31 = _MESSAGE_HEAD.size


class _ChunkEntries:
    """The message-index entries ``(channel, log_time, offset)`` of one chunk, in the
    order the messages were added; split by channel once, when the chunk is written."""

    def __init__(self) -> None:
        self._parts: list[tuple[npt.NDArray[Any], npt.NDArray[Any], npt.NDArray[Any]]] = []
        self._single: list[tuple[int, int, int]] = []  # add_message entries not in _parts
        self._by_channel: dict[int, bytes] | None = None

    def add(self, channels: npt.NDArray[Any], log_times: npt.NDArray[np.int64],
            offsets: npt.NDArray[np.int64]) -> None:
        self._settle()
        self._parts.append((channels, log_times, offsets))
        self._by_channel = None

    def add_one(self, channel: int, log_time: int, offset: int) -> None:
        self._single.append((channel, log_time, offset))
        self._by_channel = None

    def _settle(self) -> None:
        if self._single:
            rows = np.array(self._single, dtype=np.int64).reshape(-1, 3)
            self._parts.append((rows[:, 0], rows[:, 1], rows[:, 2]))
            self._single = []

    def entries(self, channel_id: int) -> bytes:
        """The serialised ``(log_time, offset)`` pairs of one channel."""
        if self._by_channel is None:
            self._settle()
            channels = np.concatenate([c for c, _, _ in self._parts]).astype(np.int64)
            pairs = np.empty((channels.shape[0], 2), dtype="<u8")
            pairs[:, 0] = np.concatenate([t for _, t, _ in self._parts])
            pairs[:, 1] = np.concatenate([o for _, _, o in self._parts])
            order = np.argsort(channels, kind="stable")
            channels, pairs = channels[order], pairs[order]
            heads = np.diff(channels, prepend=-1).nonzero()[0]
            tails = np.append(heads[1:], channels.shape[0])
            self._by_channel = {int(channels[h]): pairs[h:t].tobytes()
                                for h, t in zip(heads.tolist(), tails.tolist(), strict=True)}
        return self._by_channel.get(channel_id, b"")


class _PackedMessageIndex(MessageIndex):
    """A MessageIndex whose entries come from the chunk's :class:`_ChunkEntries`."""

    def __init__(self, channel_id: int, entries: _ChunkEntries) -> None:
        super().__init__(channel_id, [])
        self.entries = entries

    def write(self, stream: RecordBuilder) -> None:
        data = self.entries.entries(self.channel_id)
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
        self._entries = _ChunkEntries()

    def _chunk_entries(self) -> _ChunkEntries:
        """The entries of the open chunk (a new store when the chunk is empty)."""
        assert self._builder is not None
        if self._builder.num_messages == 0:
            self._entries = _ChunkEntries()
        return self._entries

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        stats = self._stats
        cb = self._builder
        assert stats is not None and cb is not None and self._finalize is not None
        entries = self._chunk_entries()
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
        if channel_id not in cb.message_indices:
            cb.message_indices[channel_id] = _PackedMessageIndex(channel_id, entries)
        buffer = cb.record_writer._buffer
        entries.add_one(channel_id, log_time, buffer.tell())
        cb.num_messages += 1
        buffer.write(_MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id,
                                        sequence, log_time, publish_time))
        buffer.write(data)
        if buffer.tell() > self._chunk_limit:
            self._finalize()

    def add_messages(self, records: list[tuple[int, int, bytes, int, int]]) -> None:
        """:meth:`add_message` of many ``(channel_id, log_time, data, publish_time,
        sequence)`` records, in order: the same bytes, as one :class:`MessageBlock`."""
        if not records:
            return
        channels, logs, datas, publishes, sequences = zip(*records, strict=True)
        self.add_block(message_block(channels, sequences, logs, publishes, datas))

    def add_block(self, block: MessageBlock) -> None:
        """Append the records of ``block`` to the open chunk: the bytes, statistics,
        chunk times and message index that one :meth:`add_message` per record makes."""
        stats = self._stats
        cb = self._builder
        assert stats is not None and cb is not None and self._finalize is not None
        ends = block.ends
        start = 0
        while start < len(block):
            entries = self._chunk_entries()
            buffer = cb.record_writer._buffer
            offset = buffer.tell()
            base = int(block.starts[start])
            # add_message finalizes the chunk right after the record that passes the limit
            room = self._chunk_limit - offset + base
            stop = min(int(np.searchsorted(ends, room, side="right")) + 1, len(block))
            stop = max(stop, start + 1)
            times = block.log_times[start:stop]
            channels = block.channels[start:stop]
            low, high = int(times.min()), int(times.max())
            if stats.message_count == 0 or low < stats.message_start_time:
                stats.message_start_time = low
            if high > stats.message_end_time:
                stats.message_end_time = high
            stats.message_count += stop - start
            if cb.num_messages == 0 or low < cb.message_start_time:
                cb.message_start_time = low
            if high > cb.message_end_time:
                cb.message_end_time = high
            cb.num_messages += stop - start
            counts = np.bincount(channels)
            present = counts.nonzero()[0].tolist()
            counted = stats.channel_message_counts
            indices = cb.message_indices
            fresh = [c for c in present if c not in counted or c not in indices]
            if fresh:  # dicts keep first-appearance order: insert new channels in that order
                for c in sorted(fresh, key=lambda c: int(np.argmax(channels == c))):
                    counted[c] += 0
                    if c not in indices:
                        indices[c] = _PackedMessageIndex(c, entries)
            for c, k in zip(present, counts[present].tolist(), strict=True):
                counted[c] += k
            entries.add(channels, times, block.starts[start:stop] + (offset - base))
            buffer.write(memoryview(block.data)[base:int(ends[stop - 1])])
            if buffer.tell() > self._chunk_limit:
                self._finalize()
            start = stop


@dataclass(frozen=True, eq=False)
class MessageBlock:
    """MCAP message records back to back, with what statistics and indexes need."""

    data: bytes  # the serialised records (shared with slices)
    starts: npt.NDArray[np.int64]  # offset of each record in ``data``
    ends: npt.NDArray[np.int64]  # offset just past each record in ``data``
    channels: npt.NDArray[np.uint16]
    sequences: npt.NDArray[np.uint32]
    log_times: npt.NDArray[np.int64]
    publish_times: npt.NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.starts.shape[0])

    def slice(self, start: int, stop: int) -> MessageBlock:
        """Records ``start:stop`` (``0 <= start <= stop <= len``), sharing ``data``."""
        return MessageBlock(self.data, self.starts[start:stop], self.ends[start:stop],
                            self.channels[start:stop],
                            self.sequences[start:stop], self.log_times[start:stop],
                            self.publish_times[start:stop])

    def records(self) -> Iterator[tuple[int, int, bytes, int, int]]:
        """``(channel_id, log_time, data, publish_time, sequence)`` of each record."""
        data = memoryview(self.data)
        for channel, log, publish, sequence, start, end in zip(
                self.channels.tolist(), self.log_times.tolist(), self.publish_times.tolist(),
                self.sequences.tolist(), self.starts.tolist(), self.ends.tolist(),
                strict=True):
            yield channel, log, bytes(data[start + HEADER_SIZE:end]), publish, sequence


def message_headers(channels: npt.ArrayLike, sequences: npt.ArrayLike,
                    log_times: npt.ArrayLike, publish_times: npt.ArrayLike,
                    body_lengths: npt.ArrayLike) -> npt.NDArray[Any]:
    """The fixed part of message records, as a structured array (:data:`MESSAGE_HEADER`;
    ``.view("V31")`` gives each header as bytes, ``.view(np.uint8)`` all of them).

    Raises ValueError for times or sequences outside the record's unsigned fields,
    as ``struct.pack`` in the stock Writer would.
    """
    log = np.asarray(log_times, dtype=np.int64)
    publish = np.asarray(publish_times, dtype=np.int64)
    seq = np.asarray(sequences, dtype=np.int64)
    chan = np.asarray(channels, dtype=np.int64)
    m = int(log.shape[0])
    if m and (int(log.min()) < 0 or int(publish.min()) < 0 or int(seq.min()) < 0
              or int(seq.max()) > 0xFFFFFFFF or int(chan.min()) < 0
              or int(chan.max()) > 0xFFFF):
        raise ValueError("expected message times >= 0, 32-bit sequences and 16-bit "
                         "channel ids, but got values outside them")
    headers = np.empty(m, dtype=MESSAGE_HEADER)
    headers["opcode"] = int(Opcode.MESSAGE)
    headers["length"] = _MESSAGE_FIXED + np.asarray(body_lengths, dtype=np.int64)
    headers["channel"] = chan
    headers["sequence"] = seq
    headers["log_time"] = log
    headers["publish_time"] = publish
    return headers


def message_block(channels: npt.ArrayLike, sequences: npt.ArrayLike, log_times: npt.ArrayLike,
                  publish_times: npt.ArrayLike, bodies: Sequence[bytes]) -> MessageBlock:
    """Serialise message records with data ``bodies``: numpy headers, one ``join``."""
    m = len(bodies)
    lengths = np.fromiter(map(len, bodies), np.int64, m)
    headers = message_headers(channels, sequences, log_times, publish_times, lengths)
    parts: list[bytes] = [b""] * (2 * m)
    parts[0::2] = headers.view(f"V{HEADER_SIZE}").tolist()
    parts[1::2] = bodies
    ends = np.cumsum(lengths + HEADER_SIZE)
    return MessageBlock(b"".join(parts), ends - lengths - HEADER_SIZE, ends,
                        headers["channel"].copy(), headers["sequence"].copy(),
                        np.asarray(log_times, dtype=np.int64),
                        np.asarray(publish_times, dtype=np.int64))


def add_block(writer: Writer, block: MessageBlock) -> None:
    """Write ``block`` through any mcap Writer: :meth:`FastWriter.add_block`, or one
    ``add_message`` per record for the stock Writer (another mcap release)."""
    if isinstance(writer, FastWriter):
        writer.add_block(block)
        return
    for record in block.records():
        writer.add_message(*record)
