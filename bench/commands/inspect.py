"""``bench inspect LOG.mcap``: what a recording holds, at a glance."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("inspect")
@click.argument("log", type=click.Path(path_type=Path, dir_okay=False))
def command(log: Path) -> None:
    """Show duration, channels, DUT identity, procedures with verdicts and frame errors.

    Verdicts are scored now with the spec attached to the recording (as `bench score`
    does) unless the recording holds verdict events of its own.
    """
    from bench.recording.inspection import summarize
    from bench.safe_text import printable
    from bench.scored_recording import load_spec_for, score_file
    from drivers.errors import ActuatorBenchError

    scored: dict[str, str] = {}
    try:
        result = score_file(log, load_spec_for(None, log))
        scored = {p.name: f"{p.outcome.value} (scored now)" for p in result.procedures}
    except ActuatorBenchError:
        pass  # summarize() below reports what is wrong with the file
    for line in summarize(log, scored):
        click.echo(printable(line))  # metadata from the file: no control character acts
