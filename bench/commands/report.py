"""``bench report``: regenerate reports of a run from its recording (or its run record)."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("report")
@click.argument("log", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--format", "-f", "formats", default="terminal", show_default=True,
              help="Comma-separated report formats: terminal, json, junit, html, md.")
@click.option("--spec", "spec_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Spec file to score against (default: the spec attached to "
                                   "the recording, else the Table 4 spec).")
@click.option("-o", "--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=None, help="Directory for report files (default: beside LOG).")
def command(log: Path, formats: str, spec_path: Path | None, out_dir: Path | None) -> None:
    """Write the reports of LOG (an .mcap recording, scored now, or a run record .json).

    Exits with the run's verdict: 0 pass, 1 fail, 3 error or inconclusive
    (2 for bad input).
    """
    from bench.exit_codes import exit_code_for
    from bench.reports import parse_formats, write_reports
    from bench.scored_recording import (
        is_recording,
        load_spec_for,
        open_recording,
        print_warnings,
        read_run_with_warnings,
    )

    names = parse_formats(formats)
    spec = load_spec_for(spec_path, log) if is_recording(log) else None
    record, warnings = read_run_with_warnings(log, spec, spec_path)
    print_warnings(warnings)  # on stderr, before the reports
    recording = None
    if "html" in names and is_recording(log):
        recording = open_recording(log)
    target = out_dir if out_dir is not None else log.parent
    if not is_recording(log) and "json" in names:
        from bench.reports.formatting import report_basename

        if (target / f"{report_basename(record)}.json").resolve() == log.resolve():
            names = tuple(n for n in names if n != "json")  # never overwrite the input
            click.echo(f"note: not rewriting {log}: it is the input", err=True)
    for path in write_reports(names, record, recording, target) if names else []:
        click.echo(f"wrote {path}", err=True)
    raise SystemExit(int(exit_code_for(record.outcome)))
