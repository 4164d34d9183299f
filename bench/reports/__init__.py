"""Report formats: a registry from a format name to its writer.

Every writer has the signature ``writer(record, recording, out_dir, policy=...) -> Path |
None``:
``record`` is the :class:`bench.run_record.RunRecord`, ``recording`` the opened
:class:`bench.recording.Recording` it was scored from (or None: formats that plot
degrade gracefully), ``out_dir`` the directory to write into. It returns the file
it wrote (named after the recording: ``<stem>.json``, ``<stem>.junit.xml``,
``<stem>.html``, ``<stem>.md``), or None for ``terminal``, which prints to stdout.
Files are written by :func:`bench.output_files.write_output` with ``policy``
(:class:`~bench.output_files.OutputPolicy`: never over an input, an existing file only
with ``force``, or the next free name), through a temporary file renamed when complete.

    from bench.reports import write_reports
    paths = write_reports(["terminal", "json"], record, recording, Path("logs"))
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.errors import UsageError
from bench.output_files import NEW_FILES_ONLY, OutputPolicy
from bench.run_record import RunRecord

ReportWriter = Callable[..., "Path | None"]  # (record, recording, out_dir, policy=...)


class UnknownReportFormat(UsageError):
    """A report format name that is not in the registry."""


@dataclass(frozen=True)
class ReportFormat:
    """One report format: its name, what it is, and where its writer lives (lazily imported)."""

    name: str
    description: str
    module: str
    function: str

    def writer(self) -> ReportWriter:
        writer: ReportWriter = getattr(importlib.import_module(self.module), self.function)
        return writer


REPORT_FORMATS: dict[str, ReportFormat] = {
    item.name: item
    for item in (
        ReportFormat("terminal", "aligned table on stdout (colour on a TTY)",
                     "bench.reports.terminal", "write_terminal"),
        ReportFormat("json", "the run record, <stem>.json (bench/run_record.schema.json)",
                     "bench.reports.json_report", "write_json"),
        ReportFormat("junit", "JUnit XML for CI, <stem>.junit.xml",
                     "bench.reports.junit", "write_junit"),
        ReportFormat("html", "self-contained HTML with plots, <stem>.html",
                     "bench.reports.html", "write_html"),
        ReportFormat("md", "Markdown summary for a CI job summary, <stem>.md",
                     "bench.reports.markdown", "write_markdown"),
    )
}


def report_format(name: str) -> ReportFormat:
    """The format called ``name``; an unknown name raises an error listing the valid ones."""
    try:
        return REPORT_FORMATS[name.strip().lower()]
    except KeyError:
        raise UnknownReportFormat(
            f"expected a report format among {', '.join(REPORT_FORMATS)}, "
            f"but got {name!r}") from None


def report_writer(name: str) -> ReportWriter:
    return report_format(name).writer()


def parse_formats(formats: str | Iterable[str]) -> tuple[str, ...]:
    """Validated format names from ``"terminal,json"`` or a list of such strings."""
    items = [formats] if isinstance(formats, str) else list(formats)
    names: list[str] = []
    for item in items:
        for name in item.split(","):
            if name.strip():
                canonical = report_format(name).name
                if canonical not in names:
                    names.append(canonical)
    if not names:
        raise UnknownReportFormat(
            f"expected at least one report format among {', '.join(REPORT_FORMATS)}, "
            "but got none")
    return tuple(names)


def write_reports(formats: str | Iterable[str], record: RunRecord, recording: Any,
                  out_dir: str | Path, policy: OutputPolicy = NEW_FILES_ONLY) -> list[Path]:
    """Write ``record`` in every format named, each file by ``policy``; returns the files
    written (in order)."""
    names = parse_formats(formats)
    target = Path(out_dir)
    written: list[Path] = []
    for name in names:
        path = report_writer(name)(record, recording, target, policy=policy)
        if path is not None:
            written.append(path)
    return written
