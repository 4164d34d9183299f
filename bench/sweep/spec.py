"""The sweep file: which knobs vary, how, and what campaign each sample runs.

    [sweep]
    name = "tolerance"
    samples = 64                    # random draws (per grid point); --samples overrides
    seed = 1                        # --seed overrides
    sampling = "latin-hypercube"    # or "random"

    [campaign]                      # what each sample runs (bench run's settings)
    strategy = "cross-coupled"      # unless the knob "strategy" is swept
    procedures = ["minimum_force"]  # default: all, in campaign order
    spec = "short_spec.toml"        # default: the packaged Table 4 spec
    params = "my_actuator.toml"     # default: virtual_hw/nominal.toml

    [knobs."load.backlash1_rad"]
    distribution = "uniform"        # normal, uniform, log-uniform, choice, grid
    low = 0.003
    high = 0.005
    unit = "rad"

Relative paths are relative to the sweep file. Every knob names a ``section.key`` of
the parameter file (or ``strategy``) and the unit its field declares; its
distribution's support is checked against the field's type and range
(:func:`virtual_hw.parameter_spec.coerce`, the parameter loader's own check) when the
file is loaded, so a knob that could only give bad values is a usage error before
anything runs. Checks that relate several fields (loop rates against the step, ...)
stay with the parameter loader: a sample that breaks one is an ERROR row with the
loader's reason.

Every problem is one :class:`SweepSpecError` naming the key path,
"expected ..., but got ...". (The checks are the small declarative getters below so
they can move onto a shared TOML schema module.)
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import tomllib
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.errors import UsageError

SAMPLING_METHODS = ("latin-hypercube", "random")
DISTRIBUTIONS = ("normal", "uniform", "log-uniform", "choice", "grid")
STRATEGY_KNOB = "strategy"
# a normal knob without truncation must keep this many standard deviations inside the
# field's range (a draw beyond 5 sigma has odds of 1 in 1.7 million)
NORMAL_SIGMAS_CHECKED = 5.0


class SweepSpecError(UsageError):
    """A sweep file that is not valid."""


@dataclass(frozen=True)
class Knob:
    """One swept knob: ``section.key`` (or ``strategy``) and its distribution."""

    key: str
    distribution: str
    unit: str = ""
    low: float | None = None  # uniform, log-uniform; truncation of a normal
    high: float | None = None
    mean: float | None = None  # normal
    std: float | None = None
    values: tuple[Any, ...] = ()  # choice, grid

    @property
    def is_grid(self) -> bool:
        return self.distribution == "grid"

    def describe(self) -> str:
        unit = f" {self.unit}" if self.unit and self.unit != "1" else ""
        if self.distribution == "normal":
            cut = "" if self.low is None and self.high is None else \
                f" in [{_g(self.low, '-inf')}, {_g(self.high, 'inf')}]"
            return f"normal({self.mean:g}, {self.std:g}){cut}{unit}"
        if self.distribution in ("uniform", "log-uniform"):
            return f"{self.distribution}({self.low:g}, {self.high:g}){unit}"
        return f"{self.distribution}({', '.join(str(v) for v in self.values)}){unit}"


@dataclass(frozen=True)
class CampaignChoice:
    """The campaign every sample runs (besides its knobs)."""

    strategy: str = "cross-coupled"
    procedures: tuple[str, ...] = ()
    spec_path: Path | None = None
    params_path: Path | None = None


@dataclass(frozen=True)
class SweepSpec:
    """A loaded and checked sweep file."""

    name: str
    samples: int
    seed: int
    sampling: str
    campaign: CampaignChoice
    knobs: tuple[Knob, ...]
    source: str = "<memory>"

    @property
    def grid_knobs(self) -> tuple[Knob, ...]:
        return tuple(k for k in self.knobs if k.is_grid)

    @property
    def random_knobs(self) -> tuple[Knob, ...]:
        return tuple(k for k in self.knobs if not k.is_grid)

    def with_run_options(self, samples: int | None = None, seed: int | None = None
                         ) -> SweepSpec:
        """The command line's --samples / --seed over the file's."""
        if samples is not None and samples < 1:
            raise SweepSpecError(f"--samples: expected a count >= 1, but got {samples}")
        return dataclasses.replace(self, samples=self.samples if samples is None else samples,
                                   seed=self.seed if seed is None else seed)

    def campaign_fingerprint(self) -> str:
        """SHA-256 over what every sample runs besides its knobs: the strategy (when
        fixed), the procedures and the bytes of the spec and parameter files."""
        digest = hashlib.sha256()
        c = self.campaign
        digest.update(repr((c.strategy, c.procedures)).encode())
        for path in (c.spec_path, c.params_path):
            digest.update(b"\0" if path is None else path.read_bytes())
        return digest.hexdigest()


# -- loading ---------------------------------------------------------------------------
def load_sweep_spec(path: str | Path) -> SweepSpec:
    """Read and check a sweep file; every problem is a :class:`SweepSpecError`."""
    file = Path(path)
    try:
        data = tomllib.loads(file.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SweepSpecError(f"{file}: expected a readable sweep file, but got "
                             f"{exc.strerror or exc}") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SweepSpecError(f"{file}: expected valid TOML, but got {exc}") from None
    try:
        return parse_sweep_spec(data, base_dir=file.parent, source=str(file))
    except SweepSpecError as exc:
        raise SweepSpecError(f"{file}: {exc}") from None


def parse_sweep_spec(data: Mapping[str, Any], *, base_dir: Path = Path("."),
                     source: str = "<memory>") -> SweepSpec:
    _only_keys(data, "", ("sweep", "campaign", "knobs"))
    sweep = _table(data, "sweep", "sweep", required=True)
    _only_keys(sweep, "sweep", ("name", "samples", "seed", "sampling"))
    name = _get(sweep, "sweep.name", str, default="sweep")
    samples = _get(sweep, "sweep.samples", int, default=16)
    if samples < 1:
        raise SweepSpecError(f"sweep.samples: expected a count >= 1, but got {samples}")
    seed = _get(sweep, "sweep.seed", int, default=0)
    if seed < 0:
        raise SweepSpecError(f"sweep.seed: expected an integer >= 0, but got {seed}")
    sampling = _get(sweep, "sweep.sampling", str, default="latin-hypercube")
    if sampling not in SAMPLING_METHODS:
        raise SweepSpecError(f"sweep.sampling: expected one of {', '.join(SAMPLING_METHODS)}, "
                             f"but got {sampling!r}")
    campaign = _campaign(_table(data, "campaign", "campaign"), base_dir)
    knobs_table = _table(data, "knobs", "knobs", required=True)
    if not knobs_table:
        raise SweepSpecError("knobs: expected at least one knob, but got an empty table")
    knobs = tuple(_knob(key, _table(knobs_table, key, f"knobs.{key}"))
                  for key in knobs_table)
    return SweepSpec(name=name, samples=samples, seed=seed, sampling=sampling,
                     campaign=campaign, knobs=knobs, source=source)


def _campaign(table: Mapping[str, Any], base_dir: Path) -> CampaignChoice:
    _only_keys(table, "campaign", ("strategy", "procedures", "spec", "params"))
    strategy = _get(table, "campaign.strategy", str, default="cross-coupled")
    _check_strategy(strategy, "campaign.strategy")
    procedures = _get(table, "campaign.procedures", list, default=[])
    if not all(isinstance(p, str) for p in procedures):
        raise SweepSpecError(f"campaign.procedures: expected a list of procedure names, "
                             f"but got {procedures!r}")
    from procedures.registry import procedure_names

    known = procedure_names()
    for name in procedures:
        if name not in known:
            raise SweepSpecError(f"campaign.procedures: expected names among "
                                 f"{', '.join(known)}, but got {name!r}")
    paths: dict[str, Path | None] = {}
    for key in ("spec", "params"):
        text = _get(table, f"campaign.{key}", str, default="")
        path = (base_dir / text) if text else None
        if path is not None and not path.is_file():
            raise SweepSpecError(f"campaign.{key}: expected an existing file, but got "
                                 f"{text!r} ({path} does not exist)")
        paths[key] = path
    return CampaignChoice(strategy=strategy, procedures=tuple(procedures),
                          spec_path=paths["spec"], params_path=paths["params"])


def _knob(key: str, table: Mapping[str, Any]) -> Knob:
    where = f"knobs.{key}"
    distribution = _get(table, f"{where}.distribution", str)
    if distribution not in DISTRIBUTIONS:
        raise SweepSpecError(f"{where}.distribution: expected one of "
                             f"{', '.join(DISTRIBUTIONS)}, but got {distribution!r}")
    allowed = {"normal": ("mean", "std", "low", "high"), "uniform": ("low", "high"),
               "log-uniform": ("low", "high"), "choice": ("values",),
               "grid": ("values",)}[distribution]
    _only_keys(table, where, ("distribution", "unit", *allowed))
    unit = _get(table, f"{where}.unit", str, default="")
    if key == STRATEGY_KNOB:
        if distribution not in ("choice", "grid"):
            raise SweepSpecError(f"{where}.distribution: expected choice or grid for the "
                                 f"strategy, but got {distribution!r}")
        values = _values(table, where)
        for value in values:
            _check_strategy(value, f"{where}.values")
        return Knob(key=key, distribution=distribution, values=values)
    hint, meta = knob_field(key, where)
    _check_unit(unit, meta, where)
    if distribution in ("choice", "grid"):
        values = _values(table, where)
        checked = tuple(_coerce(key, v, hint, meta, f"{where}.values") for v in values)
        return Knob(key=key, distribution=distribution, unit=unit, values=checked)
    if _base_type(hint) is not float:
        raise SweepSpecError(f"{where}.distribution: expected choice or grid for the "
                             f"integer or text knob {key}, but got {distribution!r}")
    if distribution == "normal":
        mean = _number(table, f"{where}.mean")
        std = _number(table, f"{where}.std")
        if not std > 0:
            raise SweepSpecError(f"{where}.std: expected a number > 0, but got {std!r}")
        low = _number(table, f"{where}.low", optional=True)
        high = _number(table, f"{where}.high", optional=True)
        if low is not None and high is not None and not low < high:
            raise SweepSpecError(f"{where}: expected low < high, but got low {low:g}, "
                                 f"high {high:g}")
        support_low = low if low is not None else mean - NORMAL_SIGMAS_CHECKED * std
        support_high = high if high is not None else mean + NORMAL_SIGMAS_CHECKED * std
        for value, name in ((mean, "mean"), (support_low, "low"), (support_high, "high")):
            given = name if name == "mean" or table.get(name) is not None \
                else f"mean {'-' if name == 'low' else '+'} {NORMAL_SIGMAS_CHECKED:g} std " \
                     f"(give {name} = ... to truncate)"
            _coerce(key, value, hint, meta, f"{where}.{name}", given)
        return Knob(key=key, distribution=distribution, unit=unit, mean=mean, std=std,
                    low=low, high=high)
    low = _number(table, f"{where}.low")
    high = _number(table, f"{where}.high")
    if not low < high:
        raise SweepSpecError(f"{where}: expected low < high, but got low {low:g}, "
                             f"high {high:g}")
    if distribution == "log-uniform" and not low > 0:
        raise SweepSpecError(f"{where}.low: expected a number > 0 for a log-uniform "
                             f"distribution, but got {low:g}")
    for value, name in ((low, "low"), (high, "high")):
        _coerce(key, value, hint, meta, f"{where}.{name}")
    return Knob(key=key, distribution=distribution, unit=unit, low=low, high=high)


def knob_field(key: str, where: str) -> tuple[Any, dict[str, Any]]:
    """The type hint and the unit/range metadata of the parameter field ``section.key``."""
    sections = _knob_sections()
    section, dot, name = key.partition(".")
    if not dot or section not in sections:
        raise SweepSpecError(f"{where}: expected a knob 'section.key' with section one of "
                             f"{', '.join(sections)}, or 'strategy', but got {key!r}")
    cls = sections[section]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if name not in fields:
        raise SweepSpecError(f"{where}: expected a key of [{section}] "
                             f"({', '.join(sorted(fields))}), but got {name!r}")
    return typing.get_type_hints(cls)[name], dict(fields[name].metadata)


def _knob_sections() -> dict[str, type]:
    from virtual_hw.defects import Defects
    from virtual_hw.parameters import ActuatorParameters
    from virtual_hw.supervisor import SupervisorConfig

    sections: dict[str, type] = dict(typing.get_type_hints(ActuatorParameters))
    sections["supervisor"] = SupervisorConfig
    sections["defects"] = Defects
    return sections


def _check_unit(unit: str, meta: Mapping[str, Any], where: str) -> None:
    declared = str(meta.get("unit") or "")
    if not declared:
        if unit:
            raise SweepSpecError(f"{where}.unit: expected none (the field declares no unit), "
                                 f"but got {unit!r}")
        return
    # "rad" names "rad (half gap)": the declared unit is its first word(s) before a note
    if unit != declared and not declared.startswith(f"{unit} ("):
        raise SweepSpecError(f"{where}.unit: expected {declared!r} (the unit of the field), "
                             f"but got {unit!r}")


def _coerce(key: str, value: Any, hint: Any, meta: Mapping[str, Any], where: str,
            given: str = "") -> Any:
    from virtual_hw.errors import ParameterError
    from virtual_hw.parameter_spec import coerce

    try:
        return coerce(key, value, hint, dict(meta))
    except ParameterError as exc:
        note = f" ({given})" if given else ""
        raise SweepSpecError(f"{where}{note}: {exc}") from None


def _base_type(hint: Any) -> Any:
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if len(args) == 1 and typing.get_origin(hint) is not tuple else hint


def _check_strategy(label: Any, where: str) -> None:
    from drivers.protocol import Strategy

    try:
        if not isinstance(label, str):
            raise ValueError(label)
        Strategy.from_label(label)
    except ValueError:
        raise SweepSpecError(f"{where}: expected a strategy "
                             f"({', '.join(s.label for s in Strategy)}), but got {label!r}"
                             ) from None


# -- small getters (the declarative part) --------------------------------------------
def _table(data: Mapping[str, Any], key: str, where: str, *, required: bool = False
           ) -> Mapping[str, Any]:
    if key not in data:
        if required:
            raise SweepSpecError(f"{where}: expected a table, but got none (missing)")
        return {}
    value = data[key]
    if not isinstance(value, Mapping):
        raise SweepSpecError(f"{where}: expected a table, but got {value!r}")
    return value


_MISSING: Any = object()


def _get(table: Mapping[str, Any], where: str, kind: type, default: Any = _MISSING) -> Any:
    key = where.rpartition(".")[2]
    if key not in table:
        if default is _MISSING:
            raise SweepSpecError(f"{where}: expected a value, but got none (missing key)")
        return default
    value = table[key]
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise SweepSpecError(f"{where}: expected {_KIND_NAMES.get(kind, kind.__name__)}, "
                             f"but got {value!r}")
    return value


_KIND_NAMES = {str: "a string", int: "an integer", list: "a list"}


def _number(table: Mapping[str, Any], where: str, *, optional: bool = False) -> Any:
    key = where.rpartition(".")[2]
    if key not in table:
        if optional:
            return None
        raise SweepSpecError(f"{where}: expected a number, but got none (missing key)")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float) \
            or not math.isfinite(value):
        raise SweepSpecError(f"{where}: expected a finite number, but got {value!r}")
    return float(value)


def _values(table: Mapping[str, Any], where: str) -> tuple[Any, ...]:
    values = _get(table, f"{where}.values", list)
    if not values:
        raise SweepSpecError(f"{where}.values: expected at least one value, but got []")
    if len(set(map(repr, values))) != len(values):
        raise SweepSpecError(f"{where}.values: expected distinct values, but got {values!r}")
    return tuple(values)


def _only_keys(table: Mapping[str, Any], where: str, allowed: Sequence[str]) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        place = f"{where}.{unknown[0]}" if where else unknown[0]
        raise SweepSpecError(f"{place}: expected one of the keys {', '.join(allowed)}, "
                             f"but got an unknown key")


def _g(value: float | None, missing: str) -> str:
    return missing if value is None else f"{value:g}"
