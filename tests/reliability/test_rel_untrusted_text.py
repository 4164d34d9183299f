"""Text from outside the bench cannot break or steer an output (issue 12: items 8, 9, 10).

A DUT serial, an operator, a station id or a reason may hold control characters,
escape sequences, HTML or Markdown (typed at the command line, read from a station file,
or from a recording's metadata). JUnit XML must still parse, the Markdown report must not
render HTML, and no terminal line may carry a control character. Through the report
renderers and, end to end, ``bench run`` / ``report`` / ``inspect`` of a real recording.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from click.testing import CliRunner
from rel_support import bench_run

from bench.cli import cli
from bench.reports.junit import write_junit
from bench.reports.markdown import render_markdown
from bench.reports.terminal import render_terminal
from bench.run_record import RunRecord
from bench.safe_text import markdown_text, printable, without_traceback, xml_text
from procedures.results import Limit, MeasurementResult, ProcedureResult, ScoredRun

SERIAL = "SN\x01\x1b[2J\x1b[H<img src=x onerror=alert(1)>"
OPERATOR = "op\x1b[32m\rPASS: all 14 passed\x1b[0m\x00"
STATION = "<script>alert('x')</script>|**bold**|[PASS](javascript:alert(1))"
REASON = "gap \x07 of 27 ms\u202e(reversed)\n<b>next line</b>"
# C0 controls, DEL, C1 controls and the bidirectional overrides: never on a terminal
_CONTROL = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069]")


def hostile_record() -> RunRecord:
    limit = Limit(high=0.5, unit="s")
    procedures = (ProcedureResult("phase_step", (
        MeasurementResult.judged("phase_step", "settling_time", 0.2, limit, 0.01),
        MeasurementResult.error("phase_step", "phase_error", limit, REASON),
    ), 1_000_000, 4_000_000),)
    scored = ScoredRun(procedures, spec_hash="ab" * 32, recording="logs/demo.mcap")
    return RunRecord.from_scored(scored, {
        "dut": {"serial": SERIAL, "identity": "1.0.0\x1b]0;title\x07", "strategy": "parallel"},
        "station": {"id": STATION, "operator": OPERATOR}})


def test_junit_with_control_characters_in_every_field_is_well_formed(tmp_path: Path) -> None:
    path = write_junit(hostile_record(), None, tmp_path)
    root = ET.parse(path).getroot()  # the CI's parser: ill-formed XML raises here
    serials = [p.get("value") for p in root.iter("property") if p.get("name") == "dut.serial"]
    assert serials == [r"SN\x01\x1b[2J\x1b[H<img src=x onerror=alert(1)>"]
    errors = [e.text or "" for e in root.iter("error")]
    assert any(r"gap \x07 of 27 ms" in text for text in errors)
    assert root.find("testsuite").get("hostname") == STATION  # type: ignore[union-attr]
    text = path.read_text(encoding="utf-8")
    assert not re.search("[\x00-\x08\x0b\x0c\x0e-\x1f]", text)


def test_markdown_shows_html_and_markdown_in_fields_as_text() -> None:
    text = render_markdown(hostile_record())
    assert "<" not in text and ">" not in text.replace("&gt;", "")  # no raw HTML at all
    assert "&lt;img src=x onerror=alert(1)&gt;" in text
    assert "&lt;script&gt;" in text
    assert r"\[PASS\](javascript:alert(1))" in text and r"\*\*bold\*\*" in text
    rows = [line for line in text.splitlines() if line.startswith("| ")]
    cells = {len(re.split(r"(?<!\\)\|", row)) for row in rows[:2]}
    assert len(cells) == 1  # the escaped pipes of the station id split no cell
    assert not _CONTROL.search(text)
    reason_row = next(r for r in rows if "phase_error" in r)
    assert "next line" in reason_row  # the newline of the reason stays in its row


def test_terminal_report_prints_no_control_character() -> None:
    text = render_terminal(hostile_record(), colour=False)
    assert not _CONTROL.search(text), repr(text)
    assert r"operator op\x1b[32m\x0dPASS: all 14 passed\x1b[0m\x00" in text
    coloured = render_terminal(hostile_record(), colour=True)
    escapes = re.findall("\x1b\\[[0-9;]*m", coloured)
    assert escapes and _CONTROL.sub("", re.sub("\x1b\\[[0-9;]*m", "", coloured)) == \
        re.sub("\x1b\\[[0-9;]*m", "", coloured)  # only the report's own colour codes


@pytest.mark.parametrize("text, expected", [
    ("plain serial 12", "plain serial 12"),
    ("\x1b[2J", r"\x1b[2J"),
    ("a\tb\nc", r"a\x09b\x0ac"),
    ("\u202eabc", r"\u202eabc"),
    ("\x85", r"\x85"),
])
def test_printable_shows_every_control_character_as_an_escape(text: str, expected: str) -> None:
    assert printable(text) == expected


def test_a_traceback_inside_a_library_error_message_is_cut() -> None:
    message = ("BusError: CAN bus receive failed: Failed to receive: [Errno 104] Connection "
               "reset by peer  Traceback (most recent call last):\n  File \"x.py\", line 1")
    assert without_traceback(message) == ("BusError: CAN bus receive failed: Failed to "
                                          "receive: [Errno 104] Connection reset by peer")
    assert without_traceback("no traceback here") == "no traceback here"


def test_xml_text_and_markdown_text() -> None:
    assert xml_text("a\x01b\tc\ufffe") == r"a\x01b" + "\tc" + r"\ufffe"
    assert markdown_text("amplitude_step") == "amplitude_step"  # readable names stay
    assert markdown_text("_x_ | `y`") == r"\_x\_ \| \`y\`"


def test_hostile_identity_through_bench_run_report_and_inspect(tmp_path: Path) -> None:
    operator = OPERATOR.replace("\x00", "")  # a command line cannot carry a NUL
    proc = bench_run(tmp_path, "--procedure", "phase_step", "--report", "terminal,junit,md",
                     "--dut-serial", SERIAL, "--operator", operator)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert not _CONTROL.search(out) and not _CONTROL.search(err), (out, err)
    assert "SN\\x01\\x1b[2J" in out  # shown, escaped, not acted on
    recording = next(tmp_path.glob("*.mcap"))
    ET.parse(next(tmp_path.glob("*.junit.xml")))
    assert "<img" not in next(tmp_path.glob("*.md")).read_text(encoding="utf-8")
    runner = CliRunner()
    for args in (["report", str(recording), "-f", "terminal"], ["inspect", str(recording)],
                 ["score", str(recording)]):
        result = runner.invoke(cli, args)
        assert result.exit_code == 0, result.output
        assert not _CONTROL.search(result.stdout + result.stderr), (args, result.stdout)
        assert "op\\x1b[32m" in result.stdout or args[0] == "score"
