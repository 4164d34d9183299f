"""Declaring and checking parameter fields: unit, type and valid range.

Parameter records are frozen dataclasses whose fields carry :func:`spec`
metadata; :func:`coerce` checks one value against its field and raises
:class:`~virtual_hw.errors.ParameterError` naming the key, the expected type and
range, and the value given.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any

from virtual_hw.errors import ParameterError

_MISSING: Any = dataclasses.MISSING


def spec(unit: str, lo: float | None = None, hi: float | None = None, *,
         lo_open: bool = False, choices: tuple[Any, ...] | None = None,
         default: Any = _MISSING, allow_inf: bool = False) -> Any:
    """A dataclass field with its unit and valid range (``lo``..``hi``, inclusive
    unless ``lo_open``), or a set of ``choices``."""
    metadata = {"unit": unit, "lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices,
                "allow_inf": allow_inf}
    if default is _MISSING:
        return dataclasses.field(metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def field_types(cls: type) -> dict[str, Any]:
    """Resolved type hints of a dataclass (annotations may be strings)."""
    return typing.get_type_hints(cls)


def _expected(kind: str, meta: dict[str, Any]) -> str:
    if meta.get("choices") is not None:
        return f"one of {', '.join(repr(c) for c in meta['choices'])}"
    parts = [kind]
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and hi is not None:
        parts.append(f"in {'(' if meta.get('lo_open') else '['}{lo:g}, {hi:g}]")
    elif lo is not None:
        parts.append(f"{'>' if meta.get('lo_open') else '>='} {lo:g}")
    elif hi is not None:
        parts.append(f"<= {hi:g}")
    if meta.get("allow_inf"):
        parts.append("or inf")
    unit = meta.get("unit")
    if unit:
        parts.append(f"({unit})")
    return " ".join(parts)


def coerce(key: str, value: Any, hint: Any, meta: dict[str, Any]) -> Any:
    """Check ``value`` for the field ``key`` of type ``hint``; return it converted."""
    optional = False
    args = typing.get_args(hint)
    if type(None) in args:
        optional = True
        others = [a for a in args if a is not type(None)]
        hint = others[0] if len(others) == 1 else hint
    if optional and (value is None or (isinstance(value, str) and value.lower() == "none")):
        return None
    kind = getattr(hint, "__name__", str(hint))
    if optional:
        kind = f"{kind} or 'none'"

    def fail() -> ParameterError:
        return ParameterError(f"{key}: expected {_expected(kind, meta)}, but got {value!r}")

    if hint is bool:
        if not isinstance(value, bool):
            raise fail()
        out: Any = value
    elif hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise fail()
        out = value
    elif hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise fail()
        out = float(value)
        if math.isnan(out) or (math.isinf(out) and not (meta.get("allow_inf") and out > 0)):
            raise fail()
    elif hint is str:
        if not isinstance(value, str):
            raise fail()
        out = value
    elif typing.get_origin(hint) is tuple:
        item_types = typing.get_args(hint)
        if not isinstance(value, list | tuple) or len(value) != len(item_types):
            raise fail()
        if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value):
            raise fail()
        out = tuple(value)
    else:  # pragma: no cover - a field type the loader does not know
        raise ParameterError(f"{key}: unsupported parameter type {hint!r}")
    choices = meta.get("choices")
    if choices is not None and out not in choices:
        raise fail()
    if isinstance(out, int | float) and not isinstance(out, bool):
        lo, hi = meta.get("lo"), meta.get("hi")
        if lo is not None and (out < lo or (meta.get("lo_open") and out == lo)):
            raise fail()
        if hi is not None and out > hi:
            raise fail()
    return out


def build(cls: type, table: dict[str, Any], section: str) -> Any:
    """Build the dataclass ``cls`` from a TOML table; unknown or missing keys are errors."""
    hints = field_types(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ParameterError(
            f"{section}.{unknown[0]}: expected one of the keys of [{section}] "
            f"({', '.join(sorted(fields))}), but got an unknown key")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key = f"{section}.{name}"
        if name not in table:
            if f.default is _MISSING and f.default_factory is _MISSING:
                raise ParameterError(f"{key}: expected a value, but got none (missing key)")
            continue
        kwargs[name] = coerce(key, table[name], hints[name], dict(f.metadata))
    return cls(**kwargs)
