"""The procedure registry: names, lookup errors, parameters recorded and rebuilt."""

from __future__ import annotations

import dataclasses

import pytest

from procedures.errors import ProcedureError
from procedures.registry import (
    UnknownProcedure,
    all_procedures,
    get_procedure,
    procedure_class,
    procedure_names,
)
from procedures.spec import load_spec

TABLE4_PROCEDURES = {"minimum_force", "amplitude_step", "frequency_step", "phase_step",
                     "frequency_accuracy", "synchronization"}


def test_registry_holds_every_table4_procedure() -> None:
    assert set(procedure_names()) == TABLE4_PROCEDURES
    assert [p.name for p in all_procedures()] == list(procedure_names())


def test_unknown_name_lists_the_valid_names() -> None:
    with pytest.raises(UnknownProcedure) as info:
        procedure_class("no_such_procedure")
    message = str(info.value)
    assert "no_such_procedure" in message
    for name in TABLE4_PROCEDURES:
        assert name in message
    assert isinstance(info.value, ProcedureError)
    assert isinstance(info.value, KeyError)


def test_every_required_measurement_is_in_the_spec() -> None:
    spec = load_spec()
    for procedure in all_procedures():
        for m in procedure.measurements:
            if not m.optional:
                assert spec.procedure(procedure.name).has_measurement(m.name), m.name


@pytest.mark.parametrize("name", sorted(TABLE4_PROCEDURES))
def test_parameters_round_trip_through_the_recorded_dict(name: str) -> None:
    cls = procedure_class(name)
    spec = load_spec()
    params = get_procedure(name).parameters
    assert params == spec.procedure(name).stimulus
    changed = dataclasses.replace(params, settle_s=params.settle_s + 0.25)
    recorded = cls(changed).parameters_dict()
    assert cls.parameters_from(recorded, spec) == changed
    # unknown keys (a newer bench) are ignored; missing keys take the spec's values
    assert cls.parameters_from({"no_such_key": 1}, spec) == params
    assert cls.parameters_from(None, spec) == params


def test_parameters_are_frozen_and_typed() -> None:
    procedure = get_procedure("amplitude_step")
    with pytest.raises(dataclasses.FrozenInstanceError):
        procedure.parameters.step_n = 1.0  # type: ignore[misc]
    with pytest.raises(TypeError, match="expected parameters of type"):
        get_procedure("amplitude_step", get_procedure("phase_step").parameters)
