"""Declarative validation of the bench's TOML inputs: one way for every file.

The spec (procedures/spec.py), its stimulus tables (procedures/stimulus.py), the virtual
actuator's parameters (virtual_hw/parameter_spec.py) and station files
(drivers/station.py) declare what each key may hold as *rules* (frozen records:
:class:`Number`, :class:`Text`, :class:`Choice`, :class:`Flag`, :class:`Keys`) and check
values with them. A rule that refuses a value raises :class:`InputError`, whose text is
always ``<key path>: expected <what>, but got <value>``; each loader re-raises it as its
own error class with :func:`reraise_as` (``SpecError``, ``ParameterError``,
``ConfigError``), so the CLI exits 2 with that one line.

A :class:`Number` is checked in two steps, each with its own message:
  * its *kind*: a finite number (an int for ``integer``), with the sign the kind implies
    (``> 0``, ``>= 0``, ``!= 0``): "expected a duration > 0 (s), but got -1.0";
  * its *range*: the values for which a measurement means something and a run stays
    bounded, with the reason: "expected a value in (0, 60] s (a run stays bounded: ...),
    but got 1e+09".

Why not msgspec, pydantic or cattrs: benchmarks/validation_import.py measures what each
adds to start-up; beyond that, every message here must keep the bench's "expected ...,
but got ..." form with the key path, the range and its reason, and the inputs are a few
small tables, so translating a library's errors back would be more code than the rules.

Stdlib only and cheap to import (``bench --help`` imports drivers.station).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any, Literal

__all__ = [
    "MAX_NESTING",
    "Choice",
    "Flag",
    "InputError",
    "Keys",
    "Number",
    "Sign",
    "Text",
    "loads",
    "reraise_as",
    "shown",
]

# Arrays and tables nested deeper than this are refused: no input of the bench nests
# more than 3 deep (spec -> procedures -> measurements -> limit), and tomllib recurses
# per level, so a file of thousands of nested arrays would end in a RecursionError.
MAX_NESTING = 16
_SHOWN_CHARS = 80  # a refused value is shown up to this many characters

Sign = Literal["", ">0", ">=0", "!=0"]


class InputError(ValueError):
    """A value of a TOML input is refused: ``key``, what was ``expected``, the value."""

    def __init__(self, key: str, expected: str, value: Any, *, given: str | None = None,
                 text: str | None = None) -> None:
        self.key = key
        self.expected = expected
        self.given = shown(value) if given is None else given
        where = f"{key}: " if key else ""
        super().__init__(f"{where}{text}" if text is not None
                         else f"{where}expected {expected}, but got {self.given}")


def shown(value: Any) -> str:
    """``repr(value)``, cut to a readable length (a refused value may be huge)."""
    try:
        text = repr(value)
    except RecursionError:
        text = f"a too deeply nested {type(value).__name__}"
    return text if len(text) <= _SHOWN_CHARS else text[:_SHOWN_CHARS - 3] + "..."


@contextmanager
def reraise_as(error: Callable[[str], Exception], prefix: str = "") -> Iterator[None]:
    """Turn an :class:`InputError` inside the block into ``error(prefix + message)``."""
    try:
        yield
    except InputError as exc:
        raise error(f"{prefix}{exc}") from None


def _is_number(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, int | float)


def _g(x: float) -> str:
    """A bound as text: whole numbers in full (1000000, not 1e+06), others as %g."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


@dataclass(frozen=True)
class Number:
    """A number of a kind (``what``, with its ``sign``) in an allowed range, with a reason.

    ``low``/``high`` bound the range (inclusive unless ``low_open``/``high_open``);
    ``why`` says why values outside it are refused. ``allow_inf``: +inf is allowed
    (e.g. "forever"), beyond any ``high``. ``magnitude``: the range bounds the absolute
    value (a step up or down). ``non_finite``: what to say of NaN or an
    infinity when it differs from ``what`` (default: ``what``).
    """

    what: str = "a finite number"
    sign: Sign = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    unit: str = ""
    why: str = ""
    integer: bool = False
    allow_inf: bool = False
    non_finite: str = ""
    magnitude: bool = False

    def range_text(self) -> str:
        """The allowed range as text: "in (0, 60] s", ">= 0.001 s", "<= 60 s"."""
        unit = f" {self.unit}" if self.unit else ""
        if self.magnitude:
            return f"of magnitude {replace(self, magnitude=False).range_text()}"
        if self.low is not None and self.high is not None:
            return (f"in {'(' if self.low_open else '['}{_g(self.low)}, {_g(self.high)}"
                    f"{')' if self.high_open else ']'}{unit}")
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {_g(self.low)}{unit}"
        if self.high is not None:
            return f"{'<' if self.high_open else '<='} {_g(self.high)}{unit}"
        return f"any{unit}"

    def expected_range(self) -> str:
        reason = f" ({self.why})" if self.why else ""
        return f"a value {self.range_text()}{reason}"

    def _kind_error(self, value: Any) -> str | None:
        """What the value should have been, if it is not of this rule's kind."""
        if self.integer:
            if isinstance(value, bool) or not isinstance(value, int):
                return self.what
        elif not _is_number(value):
            return self.what
        number = float(value)
        if math.isnan(number) or (math.isinf(number)
                                  and not (self.allow_inf and number > 0)):
            return self.non_finite or self.what
        if ((self.sign == ">0" and not number > 0) or (self.sign == ">=0" and not number >= 0)
                or (self.sign == "!=0" and number == 0)):
            return self.what
        return None

    def in_range(self, number: float) -> bool:
        if self.allow_inf and math.isinf(number):
            return True
        if self.magnitude:
            number = abs(number)
        if self.low is not None and (number < self.low
                                     or (self.low_open and number == self.low)):
            return False
        return not (self.high is not None
                    and (number > self.high or (self.high_open and number == self.high)))

    def check(self, value: Any, key: str) -> float:
        """``value`` as a float (an int for ``integer`` rules), or :class:`InputError`."""
        wrong = self._kind_error(value)
        if wrong is not None:
            raise InputError(key, wrong, value)
        if not self.in_range(float(value)):
            raise InputError(key, self.expected_range(), value)
        return float(value)

    def check_int(self, value: Any, key: str) -> int:
        """As :meth:`check` for an ``integer`` rule, keeping the int."""
        self.check(value, key)
        return int(value)

    def bounded(self, *, low: float | None = None, high: float | None = None,
                why: str | None = None) -> Number:
        """This rule with a range given at check time (e.g. hop_s at most window_s)."""
        return replace(self, low=self.low if low is None else low,
                       high=self.high if high is None else high,
                       why=self.why if why is None else why)


@dataclass(frozen=True)
class Text:
    """A string; ``non_empty``: with something besides blanks."""

    non_empty: bool = False

    def check(self, value: Any, key: str) -> str:
        if not isinstance(value, str) or (self.non_empty and not value.strip()):
            raise InputError(key, "a non-empty string" if self.non_empty else "a string",
                             value)
        return value


@dataclass(frozen=True)
class Choice:
    """One of a fixed set of values."""

    choices: tuple[Any, ...]

    def check(self, value: Any, key: str) -> Any:
        if isinstance(value, bool) != any(isinstance(c, bool) for c in self.choices) \
                or value not in self.choices:
            raise InputError(key, f"one of {', '.join(str(c) for c in self.choices)}", value)
        return value


@dataclass(frozen=True)
class Flag:
    """true or false."""

    def check(self, value: Any, key: str) -> bool:
        if not isinstance(value, bool):
            raise InputError(key, "true or false", value)
        return value


@dataclass(frozen=True)
class Keys:
    """A table with ``required`` and ``optional`` keys (any other key is refused).

    ``per_key``: an unknown or missing key is named in the key path ("motor.x: expected
    one of the keys ..."), as station and parameter files word it; otherwise they are
    listed after the table's path ("spec.p.m: unknown key(s) x; expected keys: ..."), as
    the spec words it. ``free``: any key is allowed (a free-form table).
    """

    required: tuple[str, ...] = ()
    optional: tuple[str, ...] = ()
    per_key: bool = False
    free: bool = False

    def check(self, value: Any, key: str) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise InputError(key, "a table", value)
        valid = self.required + self.optional
        unknown = [] if self.free else [k for k in value if k not in valid]
        missing = [k for k in self.required if k not in value]
        if self.per_key:
            if unknown:
                raise InputError(_join(key, unknown[0]),
                                 f"one of the keys {', '.join(valid)}", None,
                                 given="an unknown key")
            if missing:
                raise InputError(_join(key, missing[0]), "a value", None,
                                 given="none (missing key)")
        elif unknown:
            raise InputError(key, "", None, text=f"unknown key(s) {', '.join(sorted(unknown))}"
                             f"; expected keys: {', '.join(sorted(valid))}")
        elif missing:
            raise InputError(key, "", None,
                             text=f"missing required key(s) {', '.join(missing)}")
        return value


def _join(table: str, key: str) -> str:
    return f"{table}.{key}" if table else key


def loads(text: str, source: str = "") -> dict[str, Any]:
    """``tomllib.loads``, refusing nesting deeper than :data:`MAX_NESTING`.

    ``tomllib.TOMLDecodeError`` passes through (each loader words it); too deep a
    nesting is an :class:`InputError` naming the key path where it goes too deep.
    """
    expected = f"arrays and tables nested at most {MAX_NESTING} deep"
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise InputError(source, expected, None,
                         given="nesting too deep for the TOML parser") from None
    _check_nesting(data, expected)
    return data


def _check_nesting(data: dict[str, Any], expected: str) -> None:
    """Iteratively (no recursion of its own) find a value nested too deep."""
    stack: list[tuple[Any, str, int]] = [(data, "", 0)]
    while stack:
        value, path, depth = stack.pop()
        if depth > MAX_NESTING:
            raise InputError(path, expected, None, given=f"{depth} levels")
        if isinstance(value, Mapping):
            stack.extend((v, f"{path}.{k}" if path else str(k), depth + 1)
                         for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((v, f"{path}[{i}]", depth + 1) for i, v in enumerate(value))
