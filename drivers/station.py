"""Station files: where a bench is, what it is wired to, and what DUT it tests.

A station file is TOML (see docs/station.example.toml)::

    station_id = "lab2-rig1"        # required, non-empty string
    dut_serial = "VDA-000123"       # optional string: serial of the drive under test
    operator = "A. Engineer"        # optional string

    [bus]                           # optional; absent: python-can's own configuration
    interface = "pcan"              # any python-can interface name
    channel = "PCAN_USBBUS1"        # string or integer
    bitrate = 1000000               # integer, bit/s, 10 kbit/s .. 1 Mbit/s (classic CAN)
    [bus.kwargs]                    # optional extra keyword arguments of the interface
    receive_own_messages = false    # values: string, integer, float or boolean

    [limits]                        # optional CommandLimits overrides for this DUT
    frequency_min_hz = 19.0         # working band, Hz (0 < min < max <= the DBC's
    frequency_max_hz = 23.0         #   ForceCommand.Frequency maximum, 32.767 Hz)
    eccentric_moment_kg_m = 0.02    # m r of one eccentric wheel, kg m (1e-4 .. 1)

    [spec_overrides]                # optional, free-form name -> number, for the scorer
    "amplitude.steady_state_error_pct" = 5.0

Unknown keys are refused (a typo must not silently fall back to a default).
The rules of each key (drivers/toml_schema.py) are declared below, with the reason
of each range; arrays and tables nested deeper than ``toml_schema.MAX_NESTING`` are
refused. Every validation error is a :class:`drivers.errors.ConfigError` naming the
file, the key, what was expected and what was given.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any

from drivers.bus import BusConfig, BusKwargValue
from drivers.errors import ConfigError
from drivers.input_ranges import protocol_bounds
from drivers.limits import CommandLimits
from drivers.toml_schema import InputError, Keys, Number, Text, loads, reraise_as

_TOP_KEYS = ("station_id", "dut_serial", "operator", "bus", "limits", "spec_overrides")
_BUS_KEYS = ("interface", "channel", "bitrate", "kwargs")
_LIMIT_KEYS = tuple(f.name for f in fields(CommandLimits))


@dataclass(frozen=True)
class Station:
    """A parsed, validated station file."""

    station_id: str
    bus: BusConfig | None = None
    dut_serial: str | None = None
    operator: str | None = None
    limits: CommandLimits = field(default_factory=CommandLimits)
    spec_overrides: Mapping[str, float] = field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "spec_overrides",
                           MappingProxyType(dict(self.spec_overrides)))

    def __hash__(self) -> int:
        return hash((self.station_id, self.bus, self.dut_serial, self.operator, self.limits,
                     tuple(sorted(self.spec_overrides.items()))))

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able form (for recording metadata)."""
        return {
            "station_id": self.station_id,
            "dut_serial": self.dut_serial,
            "operator": self.operator,
            "bus": None if self.bus is None else self.bus.as_dict(),
            "limits": {name: getattr(self.limits, name) for name in _LIMIT_KEYS},
            "spec_overrides": dict(self.spec_overrides),
            "source": self.source,
        }


# What each key may hold (drivers/toml_schema.py rules); ranges with their reasons.
_TOP = Keys(optional=_TOP_KEYS, per_key=True)
_BUS = Keys(optional=_BUS_KEYS, per_key=True)
_LIMITS = Keys(optional=_LIMIT_KEYS, per_key=True)
_TABLE = Keys(free=True)
_ID = Text(non_empty=True)
_TEXT = Text()
# Classic CAN runs at 10 kbit/s .. 1 Mbit/s (ISO 11898); the protocol is designed for
# 1 Mbit/s, and its periodic traffic needs a fast bus (bench busload).
_BITRATE = Number("a positive integer (bit/s)", ">0", 10_000, 1_000_000, unit="bit/s",
                  why="classic CAN bit rates", integer=True)
_OVERRIDE = Number("a number", non_finite="a finite number")
# m r of one eccentric wheel: 1e-4 .. 1 kg m (0.02 nominal). Beyond 1 kg m, 4 m r w^2 is
# over 14 kN at 19 Hz, many times what a ForceCommand can carry (3276.7 N), so the
# station's limit would limit nothing; below 1e-4 kg m no Table 4 force (300 N steps)
# can be made anywhere in the band.
_MOMENT = Number("a number > 0", ">0", 1e-4, 1.0, unit="kg m",
                 why="an eccentric wheel whose 4 m r w^2 limit means something",
                 non_finite="a finite number")


def _frequency_rule() -> Number:
    """The working band must be one a ForceCommand can carry (its Frequency field)."""
    top = protocol_bounds().frequency_max_hz
    return Number("a number > 0", ">0", 0.0, top, low_open=True, unit="Hz",
                  why=f"the ForceCommand frequency field carries 0..{top:g} Hz",
                  non_finite="a finite number")


def _parse_bus(raw: Any) -> BusConfig:
    table = _BUS.check(raw, "bus")
    interface = _TEXT.check(table["interface"], "bus.interface") \
        if "interface" in table else None
    channel = table.get("channel")
    if channel is not None and (isinstance(channel, bool) or not isinstance(channel, str | int)):
        raise InputError("bus.channel", "a string or an integer", channel)
    bitrate = _BITRATE.check_int(table["bitrate"], "bus.bitrate") if "bitrate" in table \
        else None
    kwargs: dict[str, BusKwargValue] = {}
    if "kwargs" in table:
        for name, value in _TABLE.check(table["kwargs"], "bus.kwargs").items():
            if not isinstance(value, str | int | float | bool):
                raise InputError(f"bus.kwargs.{name}", "a string, integer, float or boolean",
                                 value)
            kwargs[str(name)] = value
    return BusConfig(interface=interface, channel=channel, bitrate=bitrate, kwargs=kwargs)


def _parse_limits(raw: Any) -> CommandLimits:
    table = _LIMITS.check(raw, "limits")
    rules = {"frequency_min_hz": _frequency_rule(), "frequency_max_hz": _frequency_rule(),
             "eccentric_moment_kg_m": _MOMENT}
    defaults = CommandLimits()
    values = {name: rules[name].check(table[name], f"limits.{name}")
              if name in table else getattr(defaults, name) for name in _LIMIT_KEYS}
    limits = CommandLimits(**values)
    if not limits.frequency_min_hz < limits.frequency_max_hz:
        raise InputError(
            "limits.frequency_max_hz",
            f"a frequency above limits.frequency_min_hz = {limits.frequency_min_hz:g} Hz",
            limits.frequency_max_hz,
        )
    return limits


def parse_station(data: Mapping[str, Any], source: str = "<memory>") -> Station:
    """Validate the contents of a station file (already parsed from TOML)."""
    with reraise_as(ConfigError, f"station file {source}: "):
        table = _TOP.check(data, "")
        station_id = _ID.check(table.get("station_id"), "station_id")
        bus = _parse_bus(table["bus"]) if "bus" in table else None
        limits = _parse_limits(table["limits"]) if "limits" in table else CommandLimits()
        overrides: dict[str, float] = {}
        if "spec_overrides" in table:
            for name, value in _TABLE.check(table["spec_overrides"], "spec_overrides").items():
                overrides[str(name)] = _OVERRIDE.check(value, f"spec_overrides.{name}")
        text = {key: _TEXT.check(table[key], key) if table.get(key) is not None else None
                for key in ("dut_serial", "operator")}
    return Station(
        station_id=station_id,
        bus=bus,
        dut_serial=text["dut_serial"],
        operator=text["operator"],
        limits=limits,
        spec_overrides=overrides,
        source=source,
    )


def load_station(path: str | Path) -> Station:
    """Read and validate a station file; :class:`ConfigError` on any problem."""
    target = Path(path)
    try:
        text = target.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"station file {target}: expected an existing file, "
                          f"but it does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"station file {target}: cannot read it ({exc})") from exc
    try:
        with reraise_as(ConfigError, f"station file {target}: "):
            data = loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"station file {target}: expected TOML, but got a syntax error "
                          f"({exc})") from exc
    return parse_station(data, source=str(target))
