"""Declaring and checking parameter fields: unit, type and valid range.

Parameter records are frozen dataclasses whose fields carry :func:`spec`
metadata: the field's rule of drivers/toml_schema.py (a range with its reason, or a
set of choices). :func:`coerce` checks one value against its field and raises
:class:`~virtual_hw.errors.ParameterError` naming the key, the expected type and
range, and the value given.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any

from drivers.toml_schema import Choice, InputError, Keys, Number, Text, reraise_as
from virtual_hw.errors import ParameterError

_MISSING: Any = dataclasses.MISSING


def spec(unit: str, lo: float | None = None, hi: float | None = None, *,
         lo_open: bool = False, choices: tuple[Any, ...] | None = None,
         default: Any = _MISSING, allow_inf: bool = False, why: str = "") -> Any:
    """A dataclass field with its unit and valid range (``lo``..``hi``, inclusive
    unless ``lo_open``) and the reason for it, or a set of ``choices``."""
    metadata = {"unit": unit, "lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices,
                "allow_inf": allow_inf, "why": why}
    if default is _MISSING:
        return dataclasses.field(metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def field_types(cls: type) -> dict[str, Any]:
    """Resolved type hints of a dataclass (annotations may be strings)."""
    return typing.get_type_hints(cls)


def _number_rule(kind: str, meta: dict[str, Any], *, integer: bool) -> Number:
    unit = meta.get("unit") or ""
    return Number(f"{kind} ({unit})" if unit else kind, low=meta.get("lo"),
                  high=meta.get("hi"), low_open=bool(meta.get("lo_open")), unit=unit,
                  why=meta.get("why") or "", integer=integer,
                  allow_inf=bool(meta.get("allow_inf")))


def coerce(key: str, value: Any, hint: Any, meta: dict[str, Any]) -> Any:
    """Check ``value`` for the field ``key`` of type ``hint``; return it converted."""
    with reraise_as(ParameterError):
        return _coerce(key, value, hint, meta)


def _coerce(key: str, value: Any, hint: Any, meta: dict[str, Any]) -> Any:
    optional = False
    args = typing.get_args(hint)
    if type(None) in args:
        optional = True
        others = [a for a in args if a is not type(None)]
        hint = others[0] if len(others) == 1 else hint
    if optional and (value is None or (isinstance(value, str) and value.lower() == "none")):
        return None
    none = " or 'none'" if optional else ""
    choices = meta.get("choices")
    if choices is not None:
        if hint is int:  # the type first: 1.0 is not the side 1
            _number_rule("an integer", {}, integer=True).check(value, key)
        return Choice(tuple(choices)).check(value, key)
    if hint is bool:
        return Choice((True, False)).check(value, key)
    if hint is int:
        return _number_rule(f"an integer{none}", meta, integer=True).check_int(value, key)
    if hint is float:
        return _number_rule(f"a number{none}", meta, integer=False).check(value, key)
    if hint is str:
        return Text().check(value, key)
    if typing.get_origin(hint) is tuple:
        size = len(typing.get_args(hint))
        expected = f"a list of {size} whole numbers >= 0 ({meta.get('unit', '')})"
        if (not isinstance(value, list | tuple) or len(value) != size or not all(
                isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value)):
            raise InputError(key, expected, value)
        return tuple(value)
    raise ParameterError(f"{key}: unsupported parameter type {hint!r}")  # pragma: no cover


def build(cls: type, table: dict[str, Any], section: str) -> Any:
    """Build the dataclass ``cls`` from a TOML table; unknown or missing keys are errors."""
    hints = field_types(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    with reraise_as(ParameterError):
        Keys(optional=tuple(fields), per_key=True).check(table, section)
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key = f"{section}.{name}"
        if name not in table:
            if f.default is _MISSING and f.default_factory is _MISSING:
                raise ParameterError(f"{key}: expected a value, but got none (missing key)")
            continue
        kwargs[name] = coerce(key, table[name], hints[name], dict(f.metadata))
    return cls(**kwargs)
