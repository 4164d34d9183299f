"""``bench busload``: worst-case bus load of the protocol's periodic traffic."""

from __future__ import annotations

from pathlib import Path

import click


@click.command(name="busload")
@click.option("--bitrate", type=click.IntRange(min=1), default=1_000_000, show_default=True,
              metavar="BIT/S", help="Bus bitrate in bit/s.")
@click.option("--dbc", "dbc_file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, metavar="FILE",
              help="DBC file to analyse (default: the packaged drivers/actuator.dbc).")
def command(bitrate: int, dbc_file: Path | None) -> None:
    """Print the per-message bus load from the DBC cycle times and the total.

    Frames are counted at their worst-case length with bit stuffing (135 bits for
    8 data bytes). Exit code 0 when the total is within the 50 % budget, 1 when over.
    """
    from bench.exit_codes import ExitCode
    from drivers.busload import compute_bus_load, format_bus_load
    from drivers.codec import load_database

    database = load_database(dbc_file) if dbc_file is not None else None
    load = compute_bus_load(database, bitrate=bitrate)
    click.echo(format_bus_load(load))
    if not load.within_budget:
        raise click.exceptions.Exit(int(ExitCode.FAIL))
