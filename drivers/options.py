"""Shared click options, so every command that talks to a drive takes the same bus options.

Usage in a command::

    @click.command()
    @bus_options
    def command(interface, channel, bitrate, bus_kwarg, station, ...):
        station_record = station_from_options(station)
        config = bus_config_from_options(interface=interface, channel=channel,
                                         bitrate=bitrate, bus_kwarg=bus_kwarg,
                                         station=station_record)
        bus = open_bus(config)

Precedence: command-line options override the station file's ``[bus]`` table
field by field; with neither, the result is ``None`` and python-can's own
configuration decides (see :func:`drivers.bus.open_bus`).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import click

from drivers.bus import BusConfig, BusKwargValue, convert_kwarg_value
from drivers.station import Station, load_station

F = TypeVar("F", bound=Callable[..., Any])

_KEY_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def parse_bus_kwarg(text: str) -> tuple[str, BusKwargValue]:
    """Parse one ``key=value`` into a keyword argument (value converted); BadParameter if not."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not _KEY_RE.match(key):
        raise click.BadParameter(
            f"expected key=value with a Python identifier as key (e.g. receive_own_messages=true), "
            f"but got {text!r}",
            param_hint="'--bus-kwarg'",
        )
    return key, convert_kwarg_value(value.strip())


def parse_bus_kwargs(items: Iterable[str]) -> dict[str, BusKwargValue]:
    """Parse repeated ``key=value`` strings; a later key overrides an earlier one."""
    return dict(parse_bus_kwarg(item) for item in items)


def _bus_kwarg_callback(
    ctx: click.Context, param: click.Parameter, value: tuple[str, ...]
) -> dict[str, BusKwargValue]:
    return parse_bus_kwargs(value)


def bus_options(func: F) -> F:
    """Add ``--interface --channel --bitrate --bus-kwarg --station`` to a click command.

    The command receives ``interface`` (str|None), ``channel`` (str|None),
    ``bitrate`` (int|None), ``bus_kwarg`` (dict, already parsed) and
    ``station`` (Path|None).
    """
    decorators = [
        click.option("--interface", default=None, metavar="NAME",
                     help="python-can interface (socketcan, pcan, kvaser, vector, virtual, "
                          "socketcand, ...). Default: station file, then python-can config."),
        click.option("--channel", default=None, metavar="CHANNEL",
                     help="Interface channel (e.g. can0, PCAN_USBBUS1, 0)."),
        click.option("--bitrate", default=None, type=click.IntRange(min=1), metavar="BIT/S",
                     help="Bus bitrate in bit/s (the protocol is designed for 1000000)."),
        click.option("--bus-kwarg", "bus_kwarg", multiple=True, metavar="KEY=VALUE",
                     callback=_bus_kwarg_callback,
                     help="Extra interface keyword argument, repeatable "
                          "(e.g. --bus-kwarg host=127.0.0.1 --bus-kwarg port=29536)."),
        click.option("--station", default=None, metavar="FILE",
                     type=click.Path(dir_okay=False, path_type=Path),
                     help="Station file (TOML, see docs/station.example.toml)."),
    ]
    for decorator in reversed(decorators):
        func = decorator(func)
    return func


def station_from_options(station: Station | str | Path | None) -> Station | None:
    """Load the ``--station`` file if one was given (ConfigError if it is bad)."""
    if station is None or isinstance(station, Station):
        return station
    return load_station(station)


def bus_config_from_options(
    *,
    interface: str | None = None,
    channel: str | int | None = None,
    bitrate: int | None = None,
    bus_kwarg: Mapping[str, BusKwargValue] | Iterable[str] = (),
    station: Station | str | Path | None = None,
) -> BusConfig | None:
    """The bus to open: CLI options over the station's ``[bus]``; ``None`` if neither is set."""
    kwargs = dict(bus_kwarg) if isinstance(bus_kwarg, Mapping) else parse_bus_kwargs(bus_kwarg)
    cli = BusConfig(interface=interface, channel=channel, bitrate=bitrate, kwargs=kwargs)
    record = station_from_options(station)
    base = record.bus if record is not None and record.bus is not None else BusConfig()
    merged = base.merged(cli)
    return None if merged.is_empty else merged
