"""Bus-load budget of the protocol and the ``bench busload`` command."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from click.testing import CliRunner

from bench.cli import cli
from drivers.busload import compute_bus_load, worst_case_frame_bits
from drivers.codec import Codec, dbc_path


def test_worst_case_frame_length() -> None:
    assert worst_case_frame_bits(8) == 135  # DESIGN.md: 135 bits per 8-byte frame
    assert worst_case_frame_bits(0) == 47 + (34 - 1) // 4
    with pytest.raises(ValueError, match=r"0\.\.8 data bytes"):
        worst_case_frame_bits(9)


def test_periodic_traffic_stays_within_half_of_one_megabit() -> None:
    load = compute_bus_load(bitrate=1_000_000)
    codec = Codec()
    periodic = {m.name for m in codec.database.messages if m.cycle_time}
    assert {m.name for m in load.messages} == periodic
    expected_bits = sum(1000.0 / m.cycle_time * worst_case_frame_bits(m.length)
                        for m in codec.database.messages if m.cycle_time)
    assert load.total_bits_per_s == pytest.approx(expected_bits, rel=1e-12)
    assert load.total_percent <= 50.0
    assert load.within_budget
    assert load.total_frames_per_s <= 3_700  # DESIGN.md: about 3,700 frames/s in all
    assert sum(m.percent for m in load.messages) == pytest.approx(load.total_percent, rel=1e-9)


def test_bench_busload_prints_the_table_and_passes() -> None:
    result = CliRunner().invoke(cli, ["busload"])
    assert result.exit_code == 0, result.output
    load = compute_bus_load()
    for message in load.messages:
        row = re.search(rf"^{message.name}\s+0x{message.frame_id:03X}\s+{message.dlc}\s",
                        result.output, flags=re.MULTILINE)
        assert row, message.name
    assert f"bus load {load.total_percent:.2f} % of 1000000 bit/s" in result.output
    assert "within budget" in result.output


def test_bench_busload_fails_over_budget_at_a_low_bitrate() -> None:
    result = CliRunner().invoke(cli, ["busload", "--bitrate", "250000"])
    assert result.exit_code == 1
    assert "OVER BUDGET" in result.output


def test_bench_busload_reads_another_dbc(tmp_path: Path) -> None:
    text = dbc_path().read_text(encoding="utf-8").replace(
        'BA_ "GenMsgCycleTime" BO_ 529 10;', 'BA_ "GenMsgCycleTime" BO_ 529 1;')
    other = tmp_path / "faster.dbc"
    other.write_text(text, encoding="utf-8")
    default = CliRunner().invoke(cli, ["busload"]).output
    faster = CliRunner().invoke(cli, ["busload", "--dbc", str(other)])
    assert faster.exit_code == 0
    assert "TelemetryCurrent" in faster.output and faster.output != default


def test_bench_busload_bad_input_is_a_usage_error(tmp_path: Path) -> None:
    missing = CliRunner().invoke(cli, ["busload", "--dbc", str(tmp_path / "none.dbc")])
    assert missing.exit_code == 2
    junk = tmp_path / "junk.dbc"
    junk.write_text("this is not a DBC", encoding="utf-8")
    bad = CliRunner().invoke(cli, ["busload", "--dbc", str(junk)])
    assert bad.exit_code == 2
    assert bad.output.startswith("error: cannot load DBC")
    assert bad.output.count("\n") == 1
