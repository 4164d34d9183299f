"""Parameter file, overrides, validation errors and the parameter hash."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from drivers.limits import NOMINAL_ECCENTRIC_MOMENT_KG_M
from drivers.protocol import BAND_MAX_HZ, Strategy
from virtual_hw.errors import ParameterError
from virtual_hw.parameters import load_config, nominal_path


def test_nominal_file_loads_with_documented_paper_values() -> None:
    config = load_config()
    p = config.parameters
    assert (p.motor.resistance_ohm, p.motor.inductance_h, p.motor.pole_pairs) == (
        0.154, 0.094e-3, 7)
    assert (p.firmware.current_kp, p.firmware.current_ki) == (0.47, 768.0)
    assert (p.firmware.speed_kp, p.firmware.speed_ki, p.firmware.position_kp) == (
        1.94, 554.0, 150.0)
    assert p.simulation.strategy is Strategy.CROSS_COUPLED
    assert math.isclose(p.load.eccentric_moment_kg_m, NOMINAL_ECCENTRIC_MOMENT_KG_M)
    assert math.isclose(config.command_limits.max_amplitude_n(21.5), 1459.9, abs_tol=0.1)
    assert config.supervisor.eccentric_moment_kg_m == p.load.eccentric_moment_kg_m


def test_nominal_sides_are_asymmetric() -> None:
    load = load_config().parameters.load
    assert load.backlash2_rad != load.backlash1_rad
    assert load.inertia2_kg_m2 != load.inertia1_kg_m2
    assert load.coulomb2_nm != load.coulomb1_nm


def test_top_of_band_fits_speed_field_and_voltage_limit() -> None:
    p = load_config().parameters
    fw = p.firmware
    w_load = 2 * math.pi * BAND_MAX_HZ + fw.position_output_limit_rad_s
    w_motor = p.load.gear_ratio * w_load
    assert w_motor * 60 / (2 * math.pi) < min(8192.0, fw.over_speed_rpm)
    back_emf = p.motor.pole_pairs * p.motor.flux_linkage_wb * w_motor
    resistive = p.motor.resistance_ohm * fw.current_limit_a
    assert back_emf + resistive < p.motor.voltage_limit_v


def test_overrides_apply_and_change_the_hash() -> None:
    nominal = load_config()
    changed = load_config(overrides=["load.backlash1_rad=0.01", "defects.phase_offset_deg=10",
                                     "simulation.default_strategy=parallel"])
    assert changed.parameters.load.backlash1_rad == 0.01
    assert changed.defects.phase_offset_deg == 10.0
    assert changed.supervisor.phase_offset_deg == 10.0
    assert changed.parameters.simulation.strategy is Strategy.PARALLEL
    assert changed.parameter_hash != nominal.parameter_hash
    assert load_config().parameter_hash == nominal.parameter_hash
    assert 0 <= nominal.parameter_hash < 2**32


def test_link_defects_come_from_the_defects_table() -> None:
    config = load_config(overrides=["defects.dropout_start_s=1.5", "defects.dropout_duration_s=inf",
                                    "defects.corrupt_every_n=7",
                                    "defects.stop_answering_at_s=none"])
    link = config.link_defects
    assert (link.dropout_start_s, link.corrupt_every_n, link.stop_answering_at_s) == (1.5, 7, None)
    assert load_config().link_defects.dropout_start_s is None


@pytest.mark.parametrize(
    ("override", "names"),
    [
        ("load.backlash1_rad=-1", ("load.backlash1_rad", "-1")),
        ("load.backlash1_rad=abc", ("load.backlash1_rad", "'abc'")),
        ("motor.pole_pairs=7.5", ("motor.pole_pairs", "int", "7.5")),
        ("motor.no_such_key=1", ("motor.no_such_key", "unknown key")),
        ("nosection.key=1", ("nosection", "section")),
        ("simulation.default_strategy=spiral", ("default_strategy", "'spiral'")),
        ("defects.stuck_encoder_side=3", ("stuck_encoder_side", "3")),
        ("simulation.step_us=30", ("simulation.step_us", "30")),
        ("just-a-word", ("section.key=value",)),
    ],
)
def test_bad_overrides_name_key_and_value(override: str, names: tuple[str, ...]) -> None:
    with pytest.raises(ParameterError) as info:
        load_config(overrides=[override])
    message = str(info.value)
    assert "expected" in message
    for name in names:
        assert name in message


def test_bad_files_are_parameter_errors(tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match="readable"):
        load_config(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[motor\n")
    with pytest.raises(ParameterError, match="valid TOML"):
        load_config(broken)
    missing_key = tmp_path / "partial.toml"
    missing_key.write_text(nominal_path().read_text().replace("pole_pairs = 7", ""))
    with pytest.raises(ParameterError, match=r"motor\.pole_pairs"):
        load_config(missing_key)
