"""``bench export LOG.mcap --format csv|blf|asc``: signals to CSV, frames to BLF/ASC."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("export")
@click.argument("log", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--format", "fmt", type=click.Choice(["csv", "blf", "asc"]), required=True,
              help="csv: one file per message with decoded signals (in a directory); "
                   "blf/asc: raw frames via python-can's writers.")
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None,
              help="Output file (blf/asc) or directory (csv); default next to LOG.")
def command(log: Path, fmt: str, output: Path | None) -> None:
    """Export a recording for spreadsheets (CSV) or CANalyzer/CANoe (BLF, ASC)."""
    from bench.recording.export import export_csv, export_frames

    if fmt == "csv":
        target = output if output is not None else log.with_name(log.stem + "_csv")
        files = export_csv(log, target)
        click.echo(f"wrote {len(files)} CSV file(s) to {target}")
    else:
        target = output if output is not None else log.with_suffix("." + fmt)
        count = export_frames(log, target, fmt)
        click.echo(f"wrote {count} frames to {target}")
