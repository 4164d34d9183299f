"""Terminal report: an aligned plain-text table, coloured only on a TTY.

Every field is passed through :func:`bench.safe_text.printable`: control characters in
an operator name, a serial or a recording's metadata are shown as escapes, so they
cannot clear the screen or print a fake verdict line.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any, TextIO

from bench.reports.formatting import (
    format_uncertainty,
    format_value,
    summary_line,
    verdict_text,
)
from bench.run_record import RunRecord
from bench.safe_text import printable
from procedures.results import Outcome

_COLOURS = {  # ANSI SGR codes
    Outcome.PASS: "32",  # green
    Outcome.FAIL: "31",  # red
    Outcome.INCONCLUSIVE: "33",  # yellow
    Outcome.ERROR: "35",  # magenta
}
_HEADERS = ("procedure", "measurement", "value", "limit", "uncertainty", "verdict", "reason")


def render_terminal(record: RunRecord, colour: bool = False) -> str:
    """The report as text: run facts, the measurement table and the summary line."""
    p = printable  # every field from outside the bench: no escape sequence reaches a terminal
    lines = [
        f"DUT {p(record.dut.serial or '?')}  firmware {p(record.dut.identity or '?')}  "
        f"strategy {p(record.dut.strategy or '?')}",
        f"station {p(record.station.id or '(none)')}  "
        f"operator {p(record.station.operator or '(not given)')}  "
        f"clock {p(record.clock_mode or '?')}  spec {p(record.spec_hash[:12] or '?')}",
    ]
    if record.recording_path:
        lines.append(f"recording {p(record.recording_path)}")
    lines.append("")
    rows: list[tuple[tuple[str, ...], Outcome]] = []
    for procedure in record.procedures:
        if not procedure.measurements:
            rows.append(((p(procedure.name), "-", "-", "-", "-", procedure.outcome.value,
                          p(procedure.reason)), procedure.outcome))
        for m in procedure.measurements:
            rows.append(((p(procedure.name), p(m.name), p(format_value(m.value, m.unit)),
                          p(m.describe_limit()), p(format_uncertainty(m)), verdict_text(m),
                          p(m.reason)), m.outcome))
    widths = [len(h) for h in _HEADERS]
    for cells, _ in rows:
        widths = [max(w, len(c)) for w, c in zip(widths, cells, strict=True)]
    right_aligned = {2, 4}  # numbers

    def line(cells: tuple[str, ...], outcome: Outcome | None) -> str:
        parts = []
        for index, (cell, width) in enumerate(zip(cells, widths, strict=True)):
            text = cell.rjust(width) if index in right_aligned else cell.ljust(width)
            if index == 5 and outcome is not None and colour:
                text = _paint(cell, outcome) + text[len(cell):]  # padding stays plain
            parts.append(text)
        return "  ".join(parts).rstrip()

    lines.append(line(_HEADERS, None))
    lines.append("  ".join("-" * w for w in widths))
    lines.extend(line(cells, outcome) for cells, outcome in rows)
    lines.append("")
    summary = p(summary_line(record))
    lines.append(_paint(summary, record.outcome) if colour else summary)
    return "\n".join(lines) + "\n"


def stream_wants_colour(stream: Any) -> bool:
    """Colour only on a TTY, and never when NO_COLOR is set (https://no-color.org)."""
    if os.environ.get("NO_COLOR"):
        return False
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


def write_terminal(record: RunRecord, recording: object | None, out_dir: Path,
                   stream: TextIO | None = None, policy: object = None) -> Path | None:
    """Print the table to ``stream`` (stdout by default); writes no file, returns None."""
    target = stream if stream is not None else sys.stdout
    target.write(render_terminal(record, colour=stream_wants_colour(target)))
    target.flush()
    return None


def _paint(text: str, outcome: Outcome) -> str:
    return f"\x1b[{_COLOURS[outcome]}m{text}\x1b[0m"
