"""BusConfig, open_bus errors, station files and the shared click bus options."""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Any

import can
import click
import pytest
from click.testing import CliRunner

from drivers.bus import BusConfig, convert_kwarg_value, open_bus
from drivers.errors import BusOpenError, ConfigError
from drivers.limits import CommandLimits
from drivers.options import bus_config_from_options, bus_options, parse_bus_kwarg
from drivers.station import load_station, parse_station

EXAMPLE_STATION = Path(__file__).resolve().parents[2] / "docs" / "station.example.toml"


@pytest.mark.parametrize(("text", "expected"), [
    ("500000", 500000), ("-3", -3), ("0x1F", 31), ("1e6", 1e6), ("2.5", 2.5),
    ("true", True), ("Yes", True), ("off", False), ("can0", "can0"),
    ("127.0.0.1", "127.0.0.1"), ("", ""),
])
def test_kwarg_strings_convert_sensibly(text: str, expected: Any) -> None:
    value = convert_kwarg_value(text)
    assert value == expected and type(value) is type(expected)


def test_bus_config_converts_merges_and_describes() -> None:
    base = BusConfig(interface="pcan", channel="PCAN_USBBUS1", bitrate=500_000,
                     kwargs={"fd": "false", "port": "29536"})
    assert dict(base.kwargs) == {"fd": False, "port": 29536}
    merged = base.merged(BusConfig(bitrate=1_000_000, kwargs={"fd": True}))
    assert (merged.interface, merged.channel, merged.bitrate) == ("pcan", "PCAN_USBBUS1",
                                                                   1_000_000)
    assert dict(merged.kwargs) == {"fd": True, "port": 29536}
    assert BusConfig().is_empty and not merged.is_empty
    assert merged.describe() == ("interface pcan, channel PCAN_USBBUS1, bitrate 1000000, "
                                 "fd=True, port=29536")
    assert hash(merged) == hash(base.merged(BusConfig(bitrate=1_000_000, kwargs={"fd": True})))


def test_open_bus_opens_a_virtual_bus_with_converted_kwargs() -> None:
    config = BusConfig(interface="virtual", channel="open-bus-test",
                       kwargs={"receive_own_messages": "true"})
    bus = open_bus(config)
    try:
        bus.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        echoed = bus.recv(1.0)
    finally:
        bus.shutdown()
    assert echoed is not None and echoed.arbitration_id == 0x123


def test_open_bus_without_config_uses_python_can_configuration(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-environment")
    for config in (None, BusConfig()):
        bus = open_bus(config)
        try:
            assert isinstance(bus, can.interfaces.virtual.VirtualBus)
            assert bus.channel_id == "from-environment"
        finally:
            bus.shutdown()


def test_unknown_interface_is_one_line_listing_the_valid_names() -> None:
    with pytest.raises(BusOpenError) as info:
        open_bus(BusConfig(interface="vcan", channel="x"))
    text = str(info.value)
    assert "\n" not in text
    assert "but got 'vcan'" in text
    for name in ("socketcan", "pcan", "kvaser", "vector", "virtual", "socketcand"):
        assert name in text


def test_failing_interface_is_one_line_naming_what_was_tried() -> None:
    try:
        bus = open_bus(BusConfig(interface="socketcan", channel="no-such-can9"))
    except BusOpenError as exc:
        text = str(exc)
    else:  # pragma: no cover - only on a machine that has such an interface
        bus.shutdown()
        pytest.skip("this machine opened socketcan no-such-can9")
    assert "\n" not in text
    assert text.startswith("cannot open CAN bus (interface socketcan, channel no-such-can9): ")
    assert len(text) > len("cannot open CAN bus (interface socketcan, channel no-such-can9): ")


# -- station files -----------------------------------------------------------------------

def test_example_station_file_loads() -> None:
    station = load_station(EXAMPLE_STATION)
    assert station.station_id == "lab2-rig1"
    assert station.bus == BusConfig(interface="pcan", channel="PCAN_USBBUS1",
                                    bitrate=1_000_000, kwargs={"receive_own_messages": False})
    assert station.limits == CommandLimits(19.0, 23.0, 0.02)
    assert station.as_dict()["bus"]["interface"] == "pcan"


def test_station_with_only_an_id_uses_defaults() -> None:
    station = parse_station({"station_id": "ci"})
    assert station.bus is None and station.limits == CommandLimits()
    assert dict(station.spec_overrides) == {}


@pytest.mark.parametrize(("data", "fragment"), [
    ({}, "station_id: expected a non-empty string, but got None"),
    ({"station_id": ""}, "station_id: expected a non-empty string, but got ''"),
    ({"station_id": "a", "bitrate": 5}, "bitrate: expected one of the keys station_id"),
    ({"station_id": "a", "bus": {"bitrate": "1M"}},
     "bus.bitrate: expected a positive integer (bit/s), but got '1M'"),
    ({"station_id": "a", "bus": {"bitrate": True}}, "bus.bitrate: expected a positive integer"),
    ({"station_id": "a", "bus": {"channel": 1.5}},
     "bus.channel: expected a string or an integer, but got 1.5"),
    ({"station_id": "a", "bus": {"kwargs": {"x": [1]}}},
     "bus.kwargs.x: expected a string, integer, float or boolean, but got [1]"),
    ({"station_id": "a", "limits": {"frequency_min_hz": 24.0}},
     "limits.frequency_max_hz: expected a frequency above limits.frequency_min_hz = 24 Hz, "
     "but got 23.0"),
    ({"station_id": "a", "limits": {"eccentric_moment_kg_m": -0.02}},
     "limits.eccentric_moment_kg_m: expected a number > 0, but got -0.02"),
    ({"station_id": "a", "limits": {"band": 1}}, "limits.band: expected one of the keys"),
    ({"station_id": "a", "spec_overrides": {"x": "5"}},
     "spec_overrides.x: expected a number, but got '5'"),
    ({"station_id": "a", "spec_overrides": {"x": float("nan")}},
     "spec_overrides.x: expected a finite number"),
])
def test_bad_station_contents_name_key_expectation_and_value(data: dict[str, Any],
                                                             fragment: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_station(data, source="s.toml")
    assert str(info.value).startswith("station file s.toml: ")
    assert fragment in str(info.value)


def test_bad_station_files(tmp_path: Path) -> None:
    broken = tmp_path / "broken.toml"
    broken.write_text('station_id = "a"\n[bus\n', encoding="utf-8")
    with pytest.raises(ConfigError, match="expected TOML, but got a syntax error"):
        load_station(broken)
    with pytest.raises(ConfigError, match="expected an existing file"):
        load_station(tmp_path / "missing.toml")


# -- click options ------------------------------------------------------------------------

@click.command()
@bus_options
def show_bus(interface: str | None, channel: str | None, bitrate: int | None,
             bus_kwarg: dict[str, Any], station: Path | None) -> None:
    config = bus_config_from_options(interface=interface, channel=channel, bitrate=bitrate,
                                     bus_kwarg=bus_kwarg, station=station)
    click.echo("python-can config" if config is None else repr(config.as_dict()))


def test_no_bus_options_mean_python_can_configuration() -> None:
    result = CliRunner().invoke(show_bus, [])
    assert result.exit_code == 0 and result.output.strip() == "python-can config"


def test_cli_options_override_the_station_file() -> None:
    result = CliRunner().invoke(show_bus, [
        "--station", str(EXAMPLE_STATION), "--interface", "virtual", "--bitrate", "500000",
        "--bus-kwarg", "receive_own_messages=yes", "--bus-kwarg", "port=29536"])
    assert result.exit_code == 0, result.output
    shown = ast.literal_eval(result.output)
    assert shown == {"interface": "virtual", "channel": "PCAN_USBBUS1", "bitrate": 500000,
                     "kwargs": {"receive_own_messages": True, "port": 29536}}


@pytest.mark.parametrize("bad", ["novalue", "=3", "1x=3", "a b=1"])
def test_bad_bus_kwarg_is_a_usage_error(bad: str) -> None:
    result = CliRunner().invoke(show_bus, ["--bus-kwarg", bad])
    assert result.exit_code == 2
    assert "expected key=value" in result.output and repr(bad) in result.output
    with pytest.raises(click.BadParameter):
        parse_bus_kwarg(bad)


def test_bad_station_through_options_is_a_config_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('station_id = "x"\n[bus]\nbitrate = "fast"\n', encoding="utf-8")
    with pytest.raises(ConfigError, match=r"bus\.bitrate"):
        bus_config_from_options(station=bad)
