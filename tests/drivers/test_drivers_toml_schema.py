"""The shared rules of the TOML inputs (drivers/toml_schema.py): messages, ranges, nesting."""

from __future__ import annotations

import math

import pytest

from drivers.errors import ConfigError
from drivers.toml_schema import (
    MAX_NESTING,
    Choice,
    Flag,
    InputError,
    Keys,
    Number,
    Text,
    loads,
    reraise_as,
    shown,
)

DURATION = Number("a duration > 0 (s)", ">0", 0.0, 60.0, low_open=True, unit="s",
                  why="a run stays bounded")


def message(rule: Number | Text | Choice | Flag | Keys, value: object, key: str = "a.b") -> str:
    with pytest.raises(InputError) as info:
        rule.check(value, key)
    return str(info.value)


def test_a_number_is_checked_for_its_kind_then_for_its_range() -> None:
    assert DURATION.check(2, "a.b") == 2.0 and isinstance(DURATION.check(2, "a.b"), float)
    assert message(DURATION, -1.0) == "a.b: expected a duration > 0 (s), but got -1.0"
    assert message(DURATION, "2") == "a.b: expected a duration > 0 (s), but got '2'"
    assert message(DURATION, True) == "a.b: expected a duration > 0 (s), but got True"
    assert message(DURATION, math.nan) == "a.b: expected a duration > 0 (s), but got nan"
    assert message(DURATION, 1e9) == ("a.b: expected a value in (0, 60] s (a run stays "
                                      "bounded), but got 1000000000.0")
    assert DURATION.check(60.0, "k") == 60.0


def test_range_texts_open_bounds_magnitudes_and_infinity() -> None:
    assert Number(low=1e-3).range_text() == ">= 0.001"
    assert Number(high=1e6, high_open=True, unit="Hz").range_text() == "< 1000000 Hz"
    step = Number("a non-zero step (N)", "!=0", 10.0, 100.0, unit="N", magnitude=True)
    assert step.check(-50, "k") == -50.0
    assert "of magnitude in [10, 100] N" in message(step, -5.0)
    assert message(step, 0) == "a.b: expected a non-zero step (N), but got 0"
    forever = Number(low=0.0, high=10.0, allow_inf=True)
    assert forever.check(math.inf, "k") == math.inf
    assert "but got -inf" in message(forever, -math.inf)
    whole = Number("an integer", integer=True, low=0, high=5)
    assert whole.check_int(3, "k") == 3
    assert message(whole, 3.0) == "a.b: expected an integer, but got 3.0"
    assert message(Number("a number", non_finite="a finite number"), math.inf) == (
        "a.b: expected a finite number, but got inf")
    assert DURATION.bounded(high=2.0).check(2.0, "k") == 2.0
    assert "(0, 2] s" in message(DURATION.bounded(high=2.0), 3.0)


def test_text_choice_flag() -> None:
    assert message(Text(non_empty=True), " ") == "a.b: expected a non-empty string, but got ' '"
    assert message(Choice(("x", "y")), "z") == "a.b: expected one of x, y, but got 'z'"
    assert message(Choice((0, 1)), True) == "a.b: expected one of 0, 1, but got True"
    assert message(Flag(), 1) == "a.b: expected true or false, but got 1"


def test_keys_in_both_wordings() -> None:
    listed = Keys(("a",), ("b",))
    assert message(listed, {"a": 1, "c": 2}, "t") == (
        "t: unknown key(s) c; expected keys: a, b")
    assert message(listed, {"b": 1}, "t") == "t: missing required key(s) a"
    assert message(listed, [1], "t") == "t: expected a table, but got [1]"
    per_key = Keys(("a",), ("b",), per_key=True)
    assert message(per_key, {"a": 1, "c": 2}, "t") == (
        "t.c: expected one of the keys a, b, but got an unknown key")
    assert message(per_key, {}, "t") == "t.a: expected a value, but got none (missing key)"
    assert Keys(free=True).check({"anything": 1}, "t") == {"anything": 1}


def test_long_values_are_shown_cut() -> None:
    text = shown(list(range(1000)))
    assert len(text) == 80 and text.endswith("...")


def test_nesting_is_refused_with_the_key_path_or_as_a_parser_limit() -> None:
    assert loads("a = [[1]]\n[t]\nb = 2\n") == {"a": [[1]], "t": {"b": 2}}
    ok_depth = MAX_NESTING - 2  # the table t and the key a take two levels
    assert loads(f"[t]\na = {'[' * ok_depth}1{']' * ok_depth}\n")["t"]["a"]
    with pytest.raises(InputError) as info:
        loads(f"[t]\na = {'[' * MAX_NESTING}1{']' * MAX_NESTING}\n")
    assert str(info.value).startswith("t.a[0][0]")
    assert str(info.value).endswith(f"expected arrays and tables nested at most "
                                    f"{MAX_NESTING} deep, but got {MAX_NESTING + 1} levels")
    with pytest.raises(InputError, match="nesting too deep for the TOML parser"):
        loads("a = " + "[" * 5000 + "]" * 5000)


def test_reraise_as_gives_the_loaders_error_class_and_prefix() -> None:
    with pytest.raises(ConfigError) as info, reraise_as(ConfigError, "station file s: "):
        DURATION.check(-1, "limits.x")
    assert str(info.value) == "station file s: limits.x: expected a duration > 0 (s), but got -1"
