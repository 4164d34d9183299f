"""``bench recover BROKEN.mcap -o FIXED.mcap``: rewrite a cut recording with a full index."""

from __future__ import annotations

from pathlib import Path

import click

from bench.output_files import force_option


@click.command("recover")
@click.argument("broken", type=click.Path(path_type=Path, dir_okay=False))
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="Recovered recording to write (never the input nor a link to it; an "
                   "existing file only with --force).")
@force_option
def command(broken: Path, output: Path, force: bool) -> None:
    """Keep every complete chunk, metadata and attachment of BROKEN in a new indexed file."""
    from bench.recording.recover import recover
    from bench.scored_recording import print_warnings

    report = recover(broken, output, force=force)
    print_warnings([f"damaged: {p}" for p in report.integrity_problems])
    print_warnings(report.warnings)
    if report.damaged:  # what was lost is named above; the output says so too
        state = (f"is damaged ({len(report.integrity_problems)} integrity problem(s), kept in "
                 f"the output, which scores ERROR); rewrote what is readable")
    elif report.was_complete:
        state = "was complete; rewritten"
    else:
        state = "recovered"
    click.echo(f"{broken} {state}: {report.messages} messages in {report.chunks} chunks, "
               f"{report.metadata} metadata, {report.attachments} attachments -> {output}")
