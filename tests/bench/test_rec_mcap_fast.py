"""FastWriter writes exactly the bytes of the mcap library's own Writer."""

from __future__ import annotations

import io
import random
import struct

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from bench.recording.mcap_fast import FastWriter, add_block, message_block, message_headers


def _write(writer_type: type[Writer], chunk_size: int) -> bytes:
    rng = random.Random(7)
    out = io.BytesIO()
    writer = writer_type(out, chunk_size=chunk_size)
    writer.start(profile="", library="test")
    schema = writer.register_schema("s", "jsonschema", b"{}")
    channels = [writer.register_channel(f"/c{i}", "json", schema) for i in range(3)]
    for i in range(3000):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
        log = 1_000_000 * i + rng.randrange(-5000, 5000)  # not strictly in order
        writer.add_message(channels[i % 3], log, data, log + 7, sequence=i)
        if i % 700 == 0:
            writer.add_metadata("m", {"i": str(i)})
            writer.flush()
    writer.finish()
    return out.getvalue()


def test_fast_writer_output_is_identical() -> None:
    for chunk_size in (1024, 64 * 1024, 16 * 1024 * 1024):
        stock = _write(Writer, chunk_size)
        fast = _write(FastWriter, chunk_size)
        assert fast == stock
    reader = make_reader(io.BytesIO(fast), validate_crcs=True)
    assert sum(1 for _ in reader.iter_messages()) == 3000


def _write_bulk(chunk_size: int, bulk: bool) -> bytes:
    rng = random.Random(11)
    out = io.BytesIO()
    writer = FastWriter(out, chunk_size=chunk_size)
    writer.start(profile="", library="test")
    schema = writer.register_schema("s", "jsonschema", b"{}")
    channels = [writer.register_channel(f"/c{i}", "json", schema) for i in range(3)]
    records = []
    for i in range(3000):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
        log = 1_000_000 * i + rng.randrange(-5000, 5000)
        records.append((channels[rng.randrange(3)], log, data, log + 7, i))
    for start in range(0, 3000, 377):  # runs of records, a flush between some of them
        run = records[start:start + 377]
        if bulk:
            writer.add_messages(run)
        else:
            for record in run:
                writer.add_message(*record)
        if start % 3 == 0:
            writer.flush()
    writer.finish()
    return out.getvalue()


def test_bulk_add_messages_writes_the_bytes_of_one_add_message_per_record() -> None:
    for chunk_size in (512, 8 * 1024, 16 * 1024 * 1024):  # small: chunks close mid-run
        assert _write_bulk(chunk_size, bulk=True) == _write_bulk(chunk_size, bulk=False)


def _block_records(rng: random.Random, count: int) -> list[tuple[int, int, bytes, int, int]]:
    records = []
    for i in range(count):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 60)))
        log = 1_000_000 * i + rng.randrange(-5000, 5000)
        records.append((1 + rng.randrange(3), log, data, log + 11, i))
    return records


def _write_blocks(writer_type: type[Writer], chunk_size: int, blocks: bool) -> bytes:
    rng = random.Random(3)
    out = io.BytesIO()
    writer = writer_type(out, chunk_size=chunk_size)
    writer.start(profile="", library="test")
    schema = writer.register_schema("s", "jsonschema", b"{}")
    for i in range(3):
        writer.register_channel(f"/c{i}", "json", schema)
    records = _block_records(rng, 2000)
    for start in range(0, len(records), 301):
        run = records[start:start + 301]
        if blocks:
            channels, logs, datas, publishes, sequences = zip(*run, strict=True)
            block = message_block(channels, sequences, logs, publishes, datas)
            cut = rng.randrange(len(run) + 1)  # slices share the bytes of their block
            add_block(writer, block.slice(0, cut))
            add_block(writer, block.slice(cut, len(run)))
        else:
            for record in run:
                writer.add_message(*record)
        if start % 2 == 0:
            writer.flush()
    writer.finish()
    return out.getvalue()


def test_message_blocks_write_the_stock_writers_bytes_through_either_writer() -> None:
    for chunk_size in (700, 16 * 1024, 16 * 1024 * 1024):  # small: chunks close mid-block
        stock = _write_blocks(Writer, chunk_size, blocks=False)
        assert _write_blocks(FastWriter, chunk_size, blocks=True) == stock
        assert _write_blocks(Writer, chunk_size, blocks=True) == stock  # the fallback path
    reader = make_reader(io.BytesIO(stock), validate_crcs=True)
    assert sum(1 for _ in reader.iter_messages()) == 2000


def test_message_headers_refuse_what_struct_would_refuse() -> None:
    with pytest.raises(ValueError, match="expected message times"):
        message_headers([1], [0], [-1], [0], [0])
    with pytest.raises(ValueError, match="expected message times"):
        message_headers([1], [1 << 32], [0], [0], [0])
    head = message_headers([2], [5], [7], [9], [3])
    assert head.view("V31").tolist()[0] == struct.pack("<BQHIQQ", 5, 25, 2, 5, 7, 9)
