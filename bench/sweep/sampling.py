"""Drawing the samples of a sweep from its seed.

The random knobs (normal, uniform, log-uniform, choice) are one point each in the unit
hypercube: a Latin hypercube (:class:`scipy.stats.qmc.LatinHypercube`, every knob's
range cut into ``samples`` strata, each stratum used once) or plain random points
(:func:`numpy.random.default_rng`), both from the seed, mapped to each knob by its
inverse CDF. The grid knobs form a full factorial; every grid point gets the same
random draws (common random numbers), so a grid over the strategy compares both
strategies on the same actuators. ``samples`` draws x grid points = the sweep's size;
sample ``index`` = grid point x samples + draw.

A sample is named ``s<index>-<hash>``: the hash (SHA-256, 12 hex digits) covers its
knob values and the campaign fingerprint (:meth:`SweepSpec.campaign_fingerprint`), so
a rerun recognises a sample it has done and a changed sweep never reuses one it has
not.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.sweep.spec import STRATEGY_KNOB, Knob, SweepSpec


@dataclass(frozen=True)
class Sample:
    """One sample: its index, its knob values (in the sweep file's order), its hash."""

    index: int
    values: tuple[tuple[str, Any], ...]
    digest: str
    strategy: str

    @property
    def name(self) -> str:
        return f"s{self.index:04d}-{self.digest}"

    @property
    def overrides(self) -> tuple[str, ...]:
        """The ``section.key=value`` overrides of the virtual actuator (``bench run
        --virtual-set``), the strategy apart."""
        return tuple(f"{key}={_toml_value(value)}" for key, value in self.values
                     if key != STRATEGY_KNOB)

    @property
    def parameters(self) -> dict[str, Any]:
        return dict(self.values)

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "name": self.name, "hash": self.digest,
                "strategy": self.strategy, "parameters": self.parameters}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Sample:
        return cls(index=int(data["index"]), digest=str(data["hash"]),
                   strategy=str(data["strategy"]),
                   values=tuple((str(k), v) for k, v in dict(data["parameters"]).items()))


def plan_samples(spec: SweepSpec) -> tuple[Sample, ...]:
    """Every sample of ``spec`` (grid points x ``spec.samples`` draws), reproducibly."""
    random_knobs = spec.random_knobs
    unit = _unit_points(spec.samples, len(random_knobs), spec.seed, spec.sampling)
    draws = [[_from_unit(knob, float(u)) for knob, u in zip(random_knobs, row, strict=True)]
             for row in unit]
    grid = spec.grid_knobs
    grid_points = list(itertools.product(*(k.values for k in grid))) or [()]
    fingerprint = spec.campaign_fingerprint()
    samples: list[Sample] = []
    for point_index, point in enumerate(grid_points):
        by_key = {k.key: v for k, v in zip(grid, point, strict=True)}
        for draw_index, draw in enumerate(draws):
            by_key.update({k.key: v for k, v in zip(random_knobs, draw, strict=True)})
            values = tuple((k.key, by_key[k.key]) for k in spec.knobs)
            strategy = str(by_key.get(STRATEGY_KNOB, spec.campaign.strategy))
            samples.append(Sample(index=point_index * spec.samples + draw_index,
                                  values=values, strategy=strategy,
                                  digest=sample_digest(values, strategy, fingerprint)))
    return tuple(samples)


def sample_digest(values: tuple[tuple[str, Any], ...], strategy: str, fingerprint: str) -> str:
    text = json.dumps({"knobs": [list(v) for v in values], "strategy": strategy,
                       "campaign": fingerprint}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _unit_points(count: int, dimensions: int, seed: int, method: str) -> np.ndarray:
    if dimensions == 0:
        return np.zeros((count, 0))
    if method == "latin-hypercube":
        from scipy.stats import qmc

        points: np.ndarray = qmc.LatinHypercube(d=dimensions, seed=seed).random(count)
        return points
    return np.random.default_rng(seed).random((count, dimensions))


def _from_unit(knob: Knob, u: float) -> Any:
    """The value of ``knob`` at quantile ``u`` (0 <= u < 1) of its distribution."""
    if knob.distribution == "uniform":
        assert knob.low is not None and knob.high is not None
        return _round(knob.low + u * (knob.high - knob.low))
    if knob.distribution == "log-uniform":
        assert knob.low is not None and knob.high is not None
        lo, hi = math.log(knob.low), math.log(knob.high)
        return _round(math.exp(lo + u * (hi - lo)))
    if knob.distribution == "normal":
        from scipy.stats import norm

        assert knob.mean is not None and knob.std is not None
        # truncation: the quantile is taken inside the CDF range of [low, high]
        lo = 0.0 if knob.low is None else float(norm.cdf(knob.low, knob.mean, knob.std))
        hi = 1.0 if knob.high is None else float(norm.cdf(knob.high, knob.mean, knob.std))
        q = min(max(lo + u * (hi - lo), 1e-12), 1.0 - 1e-12)
        value = float(norm.ppf(q, knob.mean, knob.std))
        if knob.low is not None:
            value = max(value, knob.low)
        if knob.high is not None:
            value = min(value, knob.high)
        return _round(value)
    # choice: equal strata of the unit interval
    return knob.values[min(int(u * len(knob.values)), len(knob.values) - 1)]


def _round(value: float) -> float:
    """12 significant digits: the value written to the override, its TOML text and the
    hash stay the same on every machine."""
    return float(f"{value:.12g}")


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, float):
        return repr(value)
    return str(value)
