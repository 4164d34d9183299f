"""The acceptance spec (Table 4) as data: load, validate, look up, override.

``load_spec()`` reads the packaged ``procedures/table4.toml`` (or a given file) into
frozen records (:mod:`procedures.spec_records`) and validates it: every error names
the key and what was expected, unknown keys are rejected with the list of valid ones,
and each limit's declared uncertainty must be at most a quarter of its tolerance
(4:1 test uncertainty ratio; tolerance per limit kind in :mod:`procedures.spec_records`).
Each procedure of the spec must be a registered one, with the measurements it declares,
and its ``parameters`` table is the stimulus of the procedure (validated into the
record of :mod:`procedures.stimulus`, attached as ``ProcedureSpec.stimulus``; the
observation must cover every span scored).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.resources
import math
import tomllib
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

from procedures.errors import SpecError
from procedures.results import Limit
from procedures.spec_records import (
    BAND_CENTERS,
    ESTIMATORS,
    FITS,
    METRICS,
    OVERRIDE_FIELDS,
    TEST_UNCERTAINTY_RATIO,
    AnalysisSettings,
    Band,
    MeasurementSpec,
    ProcedureSpec,
    RegressionRule,
    Spec,
    limit_tolerance,
)

_SINE_FIT_ESTIMATORS = ESTIMATORS[1:]

__all__ = [
    "AnalysisSettings",
    "Band",
    "MeasurementSpec",
    "ProcedureSpec",
    "RegressionRule",
    "Spec",
    "apply_overrides",
    "default_spec_path",
    "limit_tolerance",
    "load_spec",
    "packaged_spec",
    "parse_spec",
]


def default_spec_path() -> Path:
    return Path(str(importlib.resources.files("procedures").joinpath("table4.toml")))


def load_spec(path: str | Path | None = None) -> Spec:
    """Read and validate a spec file (default: the packaged Table 4 spec)."""
    file = Path(path) if path is not None else default_spec_path()
    try:
        raw = file.read_bytes()
    except OSError as exc:
        raise SpecError(f"cannot read spec file {file}: {exc.strerror or exc}") from exc
    return load_spec_bytes(raw, source=str(file))


def load_spec_bytes(raw: bytes, *, source: str) -> Spec:
    """Validate a spec from the bytes of its file (e.g. the one attached to a recording)."""
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SpecError(f"spec file {source} is not valid TOML: {exc}") from exc
    return parse_spec(data, path=source, file_hash=hashlib.sha256(raw).hexdigest())


def apply_overrides(spec: Spec, overrides: Mapping[str, float]) -> Spec:
    """A copy of ``spec`` with station overrides applied and re-validated.

    Keys are ``<procedure>.<measurement>.<field>`` with field one of limit_low,
    limit_high, uncertainty (e.g. a station's calibrated sensor uncertainty).
    """
    procs = {p.name: p for p in spec.procedures}
    for key, value in overrides.items():
        parts = key.split(".")
        where = f"overrides.{key}"
        if len(parts) != 3 or parts[2] not in OVERRIDE_FIELDS:
            raise SpecError(f"{where}: expected a key <procedure>.<measurement>.<field> with "
                            f"field one of {', '.join(OVERRIDE_FIELDS)}, but got {key!r}")
        number = _number(value, where)
        proc = procs.get(parts[0]) or spec.procedure(parts[0])
        meas = proc.measurement(parts[1])
        try:
            if parts[2] == "uncertainty":
                new = replace(meas, uncertainty=_nonnegative(number, where))
            elif parts[2] == "limit_low":
                new = replace(meas, limit=replace(meas.limit, low=number))
            else:
                new = replace(meas, limit=replace(meas.limit, high=number))
        except ValueError as exc:
            raise SpecError(f"{where}: {exc}") from exc
        _check_tur(new, f"spec.{meas.key}")
        procs[proc.name] = replace(proc, measurements=tuple(
            new if m.name == meas.name else m for m in proc.measurements))
    merged = dict(spec.overrides)
    merged.update({k: float(v) for k, v in overrides.items()})
    return replace(spec, procedures=tuple(procs[p.name] for p in spec.procedures),
                   overrides=MappingProxyType(merged))


# -- validation -----------------------------------------------------------------------
def _fmt(value: Any) -> str:
    return repr(value) if isinstance(value, str) else f"{value!r}"


def _keys(table: Any, where: str, required: tuple[str, ...], optional: tuple[str, ...]
          ) -> Mapping[str, Any]:
    if not isinstance(table, Mapping):
        raise SpecError(f"{where}: expected a table, but got {_fmt(table)}")
    valid = required + optional
    unknown = sorted(set(table) - set(valid))
    if unknown:
        raise SpecError(f"{where}: unknown key(s) {', '.join(unknown)}; expected keys: "
                        f"{', '.join(sorted(valid))}")
    missing = [k for k in required if k not in table]
    if missing:
        raise SpecError(f"{where}: missing required key(s) {', '.join(missing)}")
    return table


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise SpecError(f"{where}: expected a finite number, but got {_fmt(value)}")
    return float(value)


def _positive(value: Any, where: str) -> float:
    if (isinstance(value, bool) or not isinstance(value, int | float)
            or not math.isfinite(value) or value <= 0):
        raise SpecError(f"{where}: expected a positive number, but got {_fmt(value)}")
    return float(value)


def _nonnegative(value: Any, where: str) -> float:
    number = _number(value, where)
    if number < 0:
        raise SpecError(f"{where}: expected a number >= 0, but got {_fmt(value)}")
    return number


def _text(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise SpecError(f"{where}: expected a non-empty string, but got {_fmt(value)}")
    return value


def _flag(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        raise SpecError(f"{where}: expected true or false, but got {_fmt(value)}")
    return value


def _choice(value: Any, where: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise SpecError(f"{where}: expected one of {', '.join(choices)}, but got {_fmt(value)}")
    return str(value)


def _span(value: Any, where: str) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise SpecError(f"{where}: expected [start, end] in seconds, but got {_fmt(value)}")
    start, end = (_number(v, f"{where}[{i}]") for i, v in enumerate(value))
    if start < 0 or end <= start:
        raise SpecError(f"{where}: expected 0 <= start < end, but got {_fmt(value)}")
    return start, end


def _harmonics(value: Any, where: str) -> tuple[int, ...]:
    if not isinstance(value, list) or not all(
            isinstance(h, int) and not isinstance(h, bool) and 2 <= h <= 10 for h in value):
        raise SpecError(f"{where}: expected a list of harmonic orders 2..10, but got "
                        f"{_fmt(value)}")
    return tuple(sorted(set(value)))


def _signal_name(value: Any, where: str) -> str:
    text = _text(value, where)
    if text.count(".") != 1 or not all(text.split(".")):
        raise SpecError(f"{where}: expected 'Message.Signal' of the DBC, but got {_fmt(value)}")
    return text


def parse_spec(data: Mapping[str, Any], *, path: str = "<memory>", file_hash: str = "") -> Spec:
    """Validate a parsed TOML document into a :class:`Spec`."""
    top = _keys(data, "spec file", ("spec", "procedures"), ("analysis",))
    head = _keys(top["spec"], "spec.spec", ("name", "rated_frequency_hz", "band_low_hz",
                                             "band_high_hz"), ("title", "source"))
    low = _positive(head["band_low_hz"], "spec.spec.band_low_hz")
    high = _positive(head["band_high_hz"], "spec.spec.band_high_hz")
    rated = _positive(head["rated_frequency_hz"], "spec.spec.rated_frequency_hz")
    if not low < high:
        raise SpecError(f"spec.spec.band_high_hz: expected above band_low_hz {low:g}, "
                        f"but got {high:g}")
    if not low <= rated <= high:
        raise SpecError(f"spec.spec.rated_frequency_hz: expected inside the working band "
                        f"{low:g}..{high:g} Hz, but got {rated:g}")
    analysis = _analysis(top.get("analysis", {}))
    procs_raw = top["procedures"]
    if not isinstance(procs_raw, Mapping) or not procs_raw:
        raise SpecError("spec.procedures: expected a table of procedures, but got "
                        f"{_fmt(procs_raw)}")
    procedures = tuple(_procedure(name, table, analysis) for name, table in procs_raw.items())
    procedures = tuple(_bind_procedure(p, (low, high)) for p in procedures)
    return Spec(name=_text(head["name"], "spec.spec.name"),
                title=str(head.get("title", "")), source=str(head.get("source", "")),
                rated_frequency_hz=rated, band_low_hz=low, band_high_hz=high,
                analysis=analysis, procedures=procedures, path=path, file_hash=file_hash)


def _bind_procedure(proc: ProcedureSpec, band_hz: tuple[float, float]) -> ProcedureSpec:
    """Check ``proc`` against the registered procedure of its name and attach its stimulus.

    The procedure must be registered; its measurements must be ones the procedure
    declares (with the unit it reports), every non-optional declared measurement must
    be present, and its parameters must build the procedure's stimulus record
    (:func:`procedures.stimulus.parameters_from_spec`).
    """
    # imported here: the registry imports the procedure modules, which use the records
    from procedures.registry import UnknownProcedure, procedure_class
    from procedures.stimulus import parameters_from_spec

    where = f"spec.{proc.name}"
    try:
        cls = procedure_class(proc.name)
    except UnknownProcedure as exc:
        raise SpecError(f"spec.procedures: {exc}") from None
    declared = {d.name: d for d in cls.measurements}
    for m in proc.measurements:
        decl = declared.get(m.name)
        if decl is None:
            raise SpecError(f"spec.{m.key}: expected a measurement the procedure declares "
                            f"({', '.join(declared)}), but got {m.name!r}")
        if m.unit != decl.unit:
            raise SpecError(f"spec.{m.key}.limit.unit: expected {decl.unit!r} (the unit "
                            f"the procedure reports), but got {m.unit!r}")
    missing = [d.name for d in cls.measurements
               if not d.optional and not proc.has_measurement(d.name)]
    if missing:
        raise SpecError(f"{where}.measurements: missing required measurement(s) "
                        f"{', '.join(missing)}")
    return replace(proc, stimulus=parameters_from_spec(cls.parameters_type, proc, band_hz))


@functools.lru_cache(maxsize=1)
def packaged_spec() -> Spec:
    """The packaged Table 4 spec, loaded once (Spec records are frozen)."""
    return load_spec()


def _analysis(table: Any) -> AnalysisSettings:
    t = _keys(table, "spec.analysis", (), ("min_fill", "max_gap_s", "harmonics",
                                           "max_rejected_frames"))
    fill = _positive(t.get("min_fill", 0.8), "spec.analysis.min_fill")
    if fill > 1:
        raise SpecError(f"spec.analysis.min_fill: expected a fraction in (0, 1], but got {fill:g}")
    defaults = AnalysisSettings()
    rejected = t.get("max_rejected_frames", defaults.max_rejected_frames)
    if isinstance(rejected, bool) or not isinstance(rejected, int) or rejected < 0:
        raise SpecError("spec.analysis.max_rejected_frames: expected a whole number of "
                        f"frames >= 0, but got {_fmt(rejected)}")
    return AnalysisSettings(
        min_fill=fill, max_gap_s=_positive(t.get("max_gap_s", 0.02), "spec.analysis.max_gap_s"),
        harmonics=_harmonics(t.get("harmonics", [2, 3]), "spec.analysis.harmonics"),
        max_rejected_frames=rejected)


def _procedure(name: str, table: Any, analysis: AnalysisSettings) -> ProcedureSpec:
    where = f"spec.{name}"
    t = _keys(table, where, ("measurements",), ("description", "parameters"))
    params: dict[str, float | tuple[float, ...]] = {}
    raw_params = t.get("parameters", {})
    if not isinstance(raw_params, Mapping):
        raise SpecError(f"{where}.parameters: expected a table, but got {_fmt(raw_params)}")
    for key, value in raw_params.items():
        if isinstance(value, list):
            params[key] = tuple(_number(v, f"{where}.parameters.{key}[{i}]")
                                for i, v in enumerate(value))
        else:
            params[key] = _number(value, f"{where}.parameters.{key}")
    meas_raw = t["measurements"]
    if not isinstance(meas_raw, Mapping) or not meas_raw:
        raise SpecError(f"{where}.measurements: expected a table of measurements, but got "
                        f"{_fmt(meas_raw)}")
    measurements = tuple(_measurement(name, m, v, analysis) for m, v in meas_raw.items())
    return ProcedureSpec(name, str(t.get("description", "")), MappingProxyType(params),
                         measurements)


_MEASUREMENT_REQUIRED = ("signal", "estimator", "span_s", "limit", "uncertainty", "regression")
_MEASUREMENT_OPTIONAL = ("description", "minus", "metric", "fit", "harmonics", "window_s",
                         "hop_s", "final_span_s", "band", "relative", "lag_correction",
                         "nominal", "target", "period", "scale", "resolution", "remove_mean")


def _measurement(proc: str, name: str, table: Any, analysis: AnalysisSettings
                 ) -> MeasurementSpec:
    where = f"spec.{proc}.{name}"
    t = _keys(table, where, _MEASUREMENT_REQUIRED, _MEASUREMENT_OPTIONAL)
    estimator = _choice(t["estimator"], f"{where}.estimator", ESTIMATORS)
    limit = _limit(t["limit"], f"{where}.limit")
    span = _span(t["span_s"], f"{where}.span_s")
    kw: dict[str, Any] = {}
    if estimator in _SINE_FIT_ESTIMATORS:
        for key in ("metric", "window_s", "hop_s"):
            if key not in t:
                raise SpecError(f"{where}: missing required key {key} (estimator {estimator})")
        kw["metric"] = _choice(t["metric"], f"{where}.metric", METRICS)
        kw["window_s"] = _positive(t["window_s"], f"{where}.window_s")
        kw["hop_s"] = _positive(t["hop_s"], f"{where}.hop_s")
        if kw["hop_s"] > kw["window_s"]:
            raise SpecError(f"{where}.hop_s: expected at most window_s {kw['window_s']:g}, "
                            f"but got {kw['hop_s']:g}")
        if kw["window_s"] > span[1] - span[0]:
            raise SpecError(f"{where}.window_s: expected at most the span length "
                            f"{span[1] - span[0]:g} s, but got {kw['window_s']:g}")
        fit = _choice(t.get("fit", "four_parameter"), f"{where}.fit", FITS)
        kw["four_parameter"] = fit == "four_parameter"
        if kw["metric"] == "frequency" and not kw["four_parameter"]:
            raise SpecError(f"{where}.fit: expected four_parameter for the frequency metric, "
                            "but got three_parameter")
    kw["harmonics"] = (_harmonics(t["harmonics"], f"{where}.harmonics") if "harmonics" in t
                       else analysis.harmonics)
    if estimator == "sine_fit_settling_time":
        if "band" not in t:
            raise SpecError(f"{where}: missing required key band (estimator {estimator})")
        kw["band"] = _band(t["band"], f"{where}.band")
        if kw["band"].center == "final_value" and "final_span_s" not in t:
            raise SpecError(f"{where}: missing required key final_span_s (band centred "
                            "on the final value)")
    if "final_span_s" in t:
        final = _span(t["final_span_s"], f"{where}.final_span_s")
        if final[0] < span[0] or final[1] > span[1]:
            raise SpecError(f"{where}.final_span_s: expected inside span_s {list(span)}, "
                            f"but got {list(final)}")
        kw["final_span_s"] = final
    if "minus" in t:
        kw["minus"] = _signal_name(t["minus"], f"{where}.minus")
    for key in ("relative", "lag_correction", "remove_mean"):
        if key in t:
            kw[key] = _flag(t[key], f"{where}.{key}")
    for key in ("nominal", "target", "scale"):
        if key in t:
            kw[key] = _number(t[key], f"{where}.{key}")
    if "period" in t:
        kw["period"] = _positive(t["period"], f"{where}.period")
    if "resolution" in t:
        kw["resolution"] = _nonnegative(t["resolution"], f"{where}.resolution")
    regression = _regression(t["regression"], f"{where}.regression", limit.unit)
    spec = MeasurementSpec(
        procedure=proc, name=name, description=str(t.get("description", "")),
        signal=_signal_name(t["signal"], f"{where}.signal"), estimator=estimator, limit=limit,
        uncertainty=_nonnegative(t["uncertainty"], f"{where}.uncertainty"),
        regression=regression, span_s=span, **kw)
    _check_tur(spec, where)
    return spec


def _limit(table: Any, where: str) -> Limit:
    t = _keys(table, where, ("unit",), ("low", "high", "informational"))
    low = _number(t["low"], f"{where}.low") if "low" in t else None
    high = _number(t["high"], f"{where}.high") if "high" in t else None
    if low is None and high is None:
        raise SpecError(f"{where}: expected a low or a high bound, but got neither")
    if low is not None and high is not None and low >= high:
        raise SpecError(f"{where}.high: expected above low {low:g}, but got {high:g}")
    unit = t["unit"]
    if not isinstance(unit, str):
        raise SpecError(f"{where}.unit: expected a string, but got {_fmt(unit)}")
    informational = _flag(t.get("informational", False), f"{where}.informational")
    return Limit(low=low, high=high, unit=unit, informational=informational)


def _band(table: Any, where: str) -> Band:
    t = _keys(table, where, ("half_width", "center"), ("unit",))
    return Band(half_width=_positive(t["half_width"], f"{where}.half_width"),
                unit=str(t.get("unit", "")),
                center=_choice(t["center"], f"{where}.center", BAND_CENTERS))


def _regression(table: Any, where: str, unit: str) -> RegressionRule:
    t = _keys(table, where, ("worse_by",), ("unit", "relative"))
    relative = _flag(t.get("relative", False), f"{where}.relative")
    worse_by = _positive(t["worse_by"], f"{where}.worse_by")
    rule_unit = t.get("unit", unit)
    if not relative and rule_unit != unit:
        raise SpecError(f"{where}.unit: expected the measurement's unit {unit!r} (or "
                        f"relative = true), but got {_fmt(rule_unit)}")
    return RegressionRule(worse_by=worse_by, relative=relative, unit=unit)


def _check_tur(spec: MeasurementSpec, where: str) -> None:
    limit = spec.limit
    if limit.low is not None and limit.high is None and spec.nominal <= limit.low:
        raise SpecError(f"{where}.nominal: expected the ideal value above the lower limit "
                        f"{limit.low:g} (it defines the tolerance), but got {spec.nominal:g}")
    tolerance = spec.tolerance
    if tolerance <= 0:
        raise SpecError(f"{where}.limit: expected a limit beyond the nominal value "
                        f"{spec.nominal:g}, but the tolerance is {tolerance:g}")
    if spec.uncertainty * TEST_UNCERTAINTY_RATIO > tolerance * (1 + 1e-12):
        raise SpecError(
            f"{where}.uncertainty: expected at most a quarter of the tolerance "
            f"{tolerance:g} {spec.unit} (4:1 test uncertainty ratio), but got "
            f"{spec.uncertainty:g} {spec.unit} (ratio {tolerance / spec.uncertainty:.2g}:1)")
