"""What the scorers need of one spec entry: the limit and how to measure it.

The spec (procedures/spec.py reading procedures/table4.toml) is owned by its
own module; this adapter reads one measurement's entry into a
:class:`MeasurementRule`, so the scorers depend on one small record. It
accepts the spec object (``spec.measurement(procedure, name)`` or a
``measurements`` mapping) or the raw TOML tables (``procedures.<p>.measurements.<m>``),
with the TOML key names of table4.toml.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from procedures.errors import SpecError
from procedures.results import Limit

DEFAULT_HARMONICS = (2, 3)  # backlash makes 2nd and 3rd harmonics (issue 5)


@dataclass(frozen=True)
class MeasurementRule:
    """Limit, declared uncertainty and analysis settings of one measurement."""

    limit: Limit
    uncertainty: float  # the bench's declared (expanded, k = 2) uncertainty, limit's unit
    estimator: str = ""
    metric: str = "amplitude"
    window_s: float = 0.1
    hop_s: float = 0.005
    span_s: tuple[float, float] | None = None  # relative to the procedure's anchor time
    final_span_s: tuple[float, float] | None = None
    band_half_width: float = 0.0
    band_center: str = "final_value"  # or "command"
    relative: bool = False
    four_parameter: bool | None = None  # None: four-parameter for frequency only
    harmonics: tuple[int, ...] = DEFAULT_HARMONICS
    target: float = 0.0
    period: float | None = None
    scale: float = 1.0
    resolution: float = 0.0
    remove_mean: bool = False
    max_gap_s: float = 0.02
    min_fill: float = 0.8


def _get(entry: Any, key: str, default: Any = None) -> Any:
    if isinstance(entry, Mapping):
        return entry.get(key, default)
    return getattr(entry, key, default)


def _entry(spec: Any, procedure: str, measurement: str) -> Any:
    if spec is None:
        raise SpecError("expected a spec to score against, but got none")
    if isinstance(spec, Mapping):
        try:
            return spec["procedures"][procedure]["measurements"][measurement]
        except (KeyError, TypeError):
            pass
    else:
        finder = getattr(spec, "measurement", None)
        if callable(finder):
            try:
                return finder(procedure, measurement)
            except (KeyError, LookupError, SpecError):
                pass
        table = getattr(spec, "measurements", None)
        if isinstance(table, Mapping):
            for key in ((procedure, measurement), f"{procedure}.{measurement}"):
                if key in table:
                    return table[key]
    raise SpecError(f"expected the spec to define {procedure}.{measurement}, but it does not")


def has_rule(spec: Any, procedure: str, measurement: str) -> bool:
    try:
        _entry(spec, procedure, measurement)
    except SpecError:
        return False
    return True


def _limit(value: Any) -> Limit:
    if isinstance(value, Limit):
        return value
    if isinstance(value, Mapping):
        return Limit(low=value.get("low"), high=value.get("high"), unit=value.get("unit", ""),
                     informational=bool(value.get("informational", False)))
    raise SpecError(f"expected a limit table, but got {value!r}")


def _span(value: Any) -> tuple[float, float] | None:
    if value is None:
        return None
    lo, hi = value
    return float(lo), float(hi)


def _spec_analysis(spec: Any, key: str, default: Any) -> Any:
    analysis = spec.get("analysis", {}) if isinstance(spec, Mapping) else getattr(
        spec, "analysis", None)
    if analysis is None:
        return default
    return _get(analysis, key, default)


def rule_for(spec: Any, procedure: str, measurement: str) -> MeasurementRule:
    """The rule of ``procedure.measurement`` in ``spec`` (SpecError if it has none)."""
    entry = _entry(spec, procedure, measurement)
    if isinstance(entry, MeasurementRule):
        return entry
    band = _get(entry, "band")
    fit = _get(entry, "fit")
    four: bool | None = None if fit is None else str(fit).startswith("four")
    if not isinstance(entry, Mapping) and hasattr(entry, "four_parameter"):
        four = bool(entry.four_parameter)  # MeasurementSpec: already resolved
    harmonics = _get(entry, "harmonics", _spec_analysis(spec, "harmonics", DEFAULT_HARMONICS))
    period = _get(entry, "period")
    return MeasurementRule(
        limit=_limit(_get(entry, "limit")),
        uncertainty=float(_get(entry, "uncertainty", 0.0)),
        estimator=str(_get(entry, "estimator", "")),
        metric=str(_get(entry, "metric", "amplitude")),
        window_s=float(_get(entry, "window_s", 0.1) or 0.1),
        hop_s=float(_get(entry, "hop_s", 0.005) or 0.005),
        span_s=_span(_get(entry, "span_s")),
        final_span_s=_span(_get(entry, "final_span_s")),
        band_half_width=float(_get(band, "half_width", 0.0)) if band is not None else 0.0,
        band_center=str(_get(band, "center", "final_value")) if band is not None
        else "final_value",
        relative=bool(_get(entry, "relative", False)),
        four_parameter=four,
        harmonics=tuple(int(h) for h in (harmonics or ())),
        target=float(_get(entry, "target", 0.0) or 0.0),
        period=None if period is None else float(period),
        scale=float(_get(entry, "scale", 1.0) or 1.0),
        resolution=float(_get(entry, "resolution", 0.0) or 0.0),
        remove_mean=bool(_get(entry, "remove_mean", False)),
        max_gap_s=float(_spec_analysis(spec, "max_gap_s", 0.02)),
        min_fill=float(_spec_analysis(spec, "min_fill", 0.8)),
    )


def limit_for(spec: Any, procedure: str, measurement: str) -> Limit:
    """The limit of a measurement, or an open informational placeholder if the spec
    has none (only used to report an ERROR that needs a limit record)."""
    try:
        return rule_for(spec, procedure, measurement).limit
    except SpecError:
        return Limit(high=math.inf, informational=True)
