"""Station files: where a bench is, what it is wired to, and what DUT it tests.

A station file is TOML (see docs/station.example.toml)::

    station_id = "lab2-rig1"        # required, non-empty string
    dut_serial = "VDA-000123"       # optional string: serial of the drive under test
    operator = "A. Engineer"        # optional string

    [bus]                           # optional; absent: python-can's own configuration
    interface = "pcan"              # any python-can interface name
    channel = "PCAN_USBBUS1"        # string or integer
    bitrate = 1000000               # positive integer, bit/s
    [bus.kwargs]                    # optional extra keyword arguments of the interface
    receive_own_messages = false    # values: string, integer, float or boolean

    [limits]                        # optional CommandLimits overrides for this DUT
    frequency_min_hz = 19.0         # working band, Hz (0 < min < max)
    frequency_max_hz = 23.0
    eccentric_moment_kg_m = 0.02    # m r of one eccentric wheel, kg m (> 0)

    [spec_overrides]                # optional, free-form name -> number, for the scorer
    "amplitude.steady_state_error_pct" = 5.0

Unknown keys are refused (a typo must not silently fall back to a default).
Every validation error is a :class:`drivers.errors.ConfigError` naming the
file, the key, what was expected and what was given.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any

from drivers.bus import BusConfig, BusKwargValue
from drivers.errors import ConfigError
from drivers.limits import CommandLimits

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


class _Checker:
    """Validation helpers that name the source file and the key."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, expected: str, value: Any) -> ConfigError:
        return ConfigError(
            f"station file {self.source}: {key}: expected {expected}, but got {value!r}"
        )

    def table(self, key: str, value: Any, allowed: tuple[str, ...] | None) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.fail(key, "a table", value)
        if allowed is not None:
            for name in value:
                if name not in allowed:
                    where = f"{key}.{name}" if key else name
                    raise self.fail(where, f"one of the keys {', '.join(allowed)}", name)
        return value

    def string(self, key: str, value: Any, *, required: bool = False) -> str | None:
        if value is None and not required:
            return None
        if not isinstance(value, str) or (required and not value.strip()):
            raise self.fail(key, "a non-empty string" if required else "a string", value)
        return value

    def number(self, key: str, value: Any, *, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, "a number", value)
        number = float(value)
        if not math.isfinite(number):
            raise self.fail(key, "a finite number", value)
        if positive and number <= 0:
            raise self.fail(key, "a number > 0", value)
        return number


def _parse_bus(check: _Checker, raw: Any) -> BusConfig:
    table = check.table("bus", raw, _BUS_KEYS)
    interface = check.string("bus.interface", table.get("interface"))
    channel = table.get("channel")
    if channel is not None and (isinstance(channel, bool) or not isinstance(channel, str | int)):
        raise check.fail("bus.channel", "a string or an integer", channel)
    bitrate = table.get("bitrate")
    if bitrate is not None and (isinstance(bitrate, bool) or not isinstance(bitrate, int)
                                or bitrate <= 0):
        raise check.fail("bus.bitrate", "a positive integer (bit/s)", bitrate)
    kwargs: dict[str, BusKwargValue] = {}
    if "kwargs" in table:
        for name, value in check.table("bus.kwargs", table["kwargs"], None).items():
            if not isinstance(value, str | int | float | bool):
                raise check.fail(f"bus.kwargs.{name}",
                                 "a string, integer, float or boolean", value)
            kwargs[str(name)] = value
    return BusConfig(interface=interface, channel=channel, bitrate=bitrate, kwargs=kwargs)


def _parse_limits(check: _Checker, raw: Any) -> CommandLimits:
    table = check.table("limits", raw, _LIMIT_KEYS)
    defaults = CommandLimits()
    values = {name: check.number(f"limits.{name}", table[name], positive=True)
              if name in table else getattr(defaults, name) for name in _LIMIT_KEYS}
    limits = CommandLimits(**values)
    if not limits.frequency_min_hz < limits.frequency_max_hz:
        raise check.fail(
            "limits.frequency_max_hz",
            f"a frequency above limits.frequency_min_hz = {limits.frequency_min_hz:g} Hz",
            limits.frequency_max_hz,
        )
    return limits


def parse_station(data: Mapping[str, Any], source: str = "<memory>") -> Station:
    """Validate the contents of a station file (already parsed from TOML)."""
    check = _Checker(source)
    table = check.table("", data, _TOP_KEYS)
    station_id = check.string("station_id", table.get("station_id"), required=True)
    assert station_id is not None
    bus = _parse_bus(check, table["bus"]) if "bus" in table else None
    limits = _parse_limits(check, table["limits"]) if "limits" in table else CommandLimits()
    overrides: dict[str, float] = {}
    if "spec_overrides" in table:
        for name, value in check.table("spec_overrides", table["spec_overrides"], None).items():
            overrides[str(name)] = check.number(f"spec_overrides.{name}", value)
    return Station(
        station_id=station_id,
        bus=bus,
        dut_serial=check.string("dut_serial", table.get("dut_serial")),
        operator=check.string("operator", table.get("operator")),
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
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"station file {target}: expected TOML, but got a syntax error "
                          f"({exc})") from exc
    return parse_station(data, source=str(target))
