"""``bench plot LOG.mcap``: time plots of decoded signals against drive time."""

from __future__ import annotations

from pathlib import Path

import click

from bench.output_files import force_option


@click.command("plot")
@click.argument("log", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--signal", "signals", multiple=True, metavar="NAME",
              help="Signal as Message.Signal, or Signal when unique (repeatable; "
                   "default: Force).")
@click.option("--procedure", default=None, help="Only the drive-time span of this procedure.")
@click.option("--from", "t_from", type=float, default=None, metavar="T",
              help="Start, drive time in s.")
@click.option("--to", "t_to", type=float, default=None, metavar="T", help="End, drive time in s.")
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Image to write, .png (or .svg, .pdf, ...) (default: LOG with .png); an "
                   "existing file only with --force.")
@force_option
def command(log: Path, signals: tuple[str, ...], procedure: str | None, t_from: float | None,
            t_to: float | None, output: Path | None, force: bool) -> None:
    """Plot decoded signals vs drive time, with procedure events marked."""
    from bench.recording.plotting import plot_recording

    target = output if output is not None else log.with_suffix(".png")
    written = plot_recording(log, target, signals or ("Force",), procedure=procedure,
                             t_from_s=t_from, t_to_s=t_to, force=force)
    click.echo(f"wrote {written}")
