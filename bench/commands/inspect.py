"""``bench inspect LOG.mcap``: what a recording holds, at a glance."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("inspect")
@click.argument("log", type=click.Path(path_type=Path, dir_okay=False))
def command(log: Path) -> None:
    """Show duration, channels, DUT identity, procedures with verdicts and frame errors."""
    from bench.recording.inspection import summarize

    for line in summarize(log):
        click.echo(line)
