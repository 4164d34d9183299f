"""Scoring throughput: sliding-window sine fits over a 10-minute 1 kHz force record.

Runs, in one process and on the same windows:
  * the bench's batched IEEE 1057 four-parameter fit (procedures.sine_fit, numpy),
  * scipy.optimize.least_squares (method "lm") on the same model, started from the same
    three-parameter fit, for a random sample of the windows (it is too slow for all),
and prints the throughput of each in record samples per second and the ratio.

Windows "as the scorer uses them": the record is the Table 4 campaign repeated back to
back (durations from procedures/table4.toml: settle + observe of each procedure, one
test point per frequency), and each measurement's windows (window, hop, fit kind,
harmonics) are slid over its span only, as procedures/measure.py does. ``--worst-case``
also slides every configuration over the WHOLE record (a far larger upper bound).
Target (issue 5): a 10-minute recording at the full telemetry rate in under 10 s.

    .venv/bin/python benchmarks/scoring.py [--minutes 10] [--scipy-windows 300] [--worst-case]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy.optimize import least_squares

from procedures.sine_fit import fit_batch
from procedures.spec import MeasurementSpec, Spec, load_spec
from procedures.synthetic_force import Step, SyntheticForce
from procedures.windowed_fit import sliding_sine_fit

TARGET_S = 10.0


def _scipy_fit(tau: np.ndarray, x: np.ndarray, start: np.ndarray, f0: float,
               harmonics: tuple[int, ...]) -> float:
    """scipy least squares of the same multi-harmonic four-parameter model; returns f."""
    def resid(p: np.ndarray) -> np.ndarray:
        w = 2 * math.pi * p[-1] * tau
        model = p[0] * np.cos(w) + p[1] * np.sin(w) + p[2]
        for k, h in enumerate(harmonics):
            model = model + p[3 + 2 * k] * np.cos(h * w) + p[4 + 2 * k] * np.sin(h * w)
        return model - x

    sol = least_squares(resid, np.concatenate([start, [f0]]), method="lm", xtol=1e-12)
    return float(sol.x[-1])


def _scorer_jobs(spec: Spec, end_us: int) -> list[tuple[MeasurementSpec, int, int]]:
    """(measurement, start, end) of every sine-fit analysis of a back-to-back campaign."""
    jobs: list[tuple[MeasurementSpec, int, int]] = []
    now = 0
    while True:
        for proc in spec.procedures:
            settle = float(proc.parameters.get("settle_s", 2.0))  # type: ignore[arg-type]
            observe = float(proc.parameters.get("observe_s", 2.0))  # type: ignore[arg-type]
            points = proc.parameters.get("frequencies_hz", (0.0,))
            for _ in points if isinstance(points, tuple) else (points,):
                anchor = now + round(settle * 1e6)
                if anchor + round(observe * 1e6) > end_us:
                    return jobs
                for m in proc.measurements:
                    if m.window_s is None:
                        continue
                    pad = round(m.window_s * 1e6)  # the scorer fits a window beyond each end
                    jobs.append((m, anchor + round(m.span_s[0] * 1e6) - pad,
                                 anchor + round(m.span_s[1] * 1e6) + pad))
                now = anchor + round(observe * 1e6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--scipy-windows", type=int, default=300)
    parser.add_argument("--worst-case", action="store_true",
                        help="also slide every configuration over the whole record")
    args = parser.parse_args()

    spec = load_spec()
    duration = args.minutes * 60.0
    # a realistic record: steps every 4 s so windows see transients as well as steady state
    truth = SyntheticForce(amplitude=Step(500.0, 800.0, 2_000_000, 0.1),
                           frequency=Step(21.5, 22.5, 3_000_000, 0.1),
                           noise_rms_n=8.0, duration_s=duration, start_us=0)
    t, x = truth.sample()
    print(f"record: {duration:g} s, {t.size} samples ({truth.drop_fraction:.0%} dropped), "
          f"8 N RMS noise, 2nd/3rd harmonics")

    jobs = _scorer_jobs(spec, int(t[-1]))
    began = time.perf_counter()
    windows = 0
    for m, start_us, end_us in jobs:
        assert m.window_s is not None and m.hop_s is not None
        fits = sliding_sine_fit(t, x, window_s=m.window_s, hop_s=m.hop_s, start_us=start_us,
                                end_us=end_us, frequency_hz=21.5,
                                four_parameter=m.four_parameter, harmonics=m.harmonics)
        windows += len(fits)
    total = time.perf_counter() - began
    rate = t.size / total
    print(f"bench sine fit, scorer's windows: {len(jobs)} measurements, {windows} windows in "
          f"{total:.2f} s -> {rate:,.0f} record samples/s ({windows / total:,.0f} windows/s); "
          f"target {duration:g} s of record in < {TARGET_S:g} s: "
          f"{'met' if total < TARGET_S else 'NOT met'}")

    configs = sorted({(m.window_s, m.hop_s, m.four_parameter, m.harmonics)
                      for m in spec.measurements if m.window_s and m.hop_s},
                     key=lambda c: (c[0] or 0, c[1] or 0))
    if args.worst_case:
        worst = 0.0
        for window_s, hop_s, four, harmonics in configs:
            assert window_s is not None and hop_s is not None
            began = time.perf_counter()
            fits = sliding_sine_fit(t, x, window_s=window_s, hop_s=hop_s, frequency_hz=21.5,
                                    four_parameter=four, harmonics=harmonics)
            elapsed = time.perf_counter() - began
            worst += elapsed
            print(f"  worst case: window {window_s:g} s hop {hop_s:g} s over the whole "
                  f"record: {len(fits)} windows in {elapsed:.2f} s")
        print(f"  worst case total {worst:.2f} s -> {t.size / worst:,.0f} record samples/s")

    # side by side on the same windows: the densest configuration (what costs most)
    window_s, hop_s, four, harmonics = min(configs, key=lambda c: c[1] or 1.0)
    assert window_s is not None and hop_s is not None
    win_us, hop_us = round(window_s * 1e6), round(hop_s * 1e6)
    centers = win_us // 2 + hop_us * np.arange((int(t[-1]) - win_us) // hop_us)
    rng = np.random.default_rng(0)
    pick = np.sort(rng.choice(centers.size, size=min(args.scipy_windows, centers.size),
                              replace=False))
    taus, xs, starts = [], [], []
    for c in centers[pick]:
        sel = (t >= c - win_us // 2) & (t < c - win_us // 2 + win_us)
        tau = (t[sel] - c) / 1e6
        taus.append(tau)
        xs.append(x[sel])
        lin = fit_batch(tau[None], x[sel][None], np.ones((1, tau.size), bool),
                        np.array([21.5]), harmonics=harmonics, four_parameter=False)
        # same three-parameter start for scipy: a, b from amplitude/phase, then harmonics 0
        a = lin.amplitude[0] * math.cos(lin.phase_rad[0])
        b = -lin.amplitude[0] * math.sin(lin.phase_rad[0])
        starts.append(np.array([a, b, lin.offset[0]] + [0.0] * (2 * len(harmonics))))
    width = max(len(v) for v in taus)
    tau_pad = np.zeros((len(taus), width))
    x_pad = np.zeros((len(taus), width))
    mask = np.zeros((len(taus), width), bool)
    for i, (tau, xv) in enumerate(zip(taus, xs, strict=True)):
        tau_pad[i, :tau.size], x_pad[i, :tau.size], mask[i, :tau.size] = tau, xv, True
    began = time.perf_counter()
    ours = fit_batch(tau_pad, x_pad, mask, np.full(len(taus), 21.5), harmonics=harmonics,
                     four_parameter=True)
    ours_s = time.perf_counter() - began
    began = time.perf_counter()
    theirs = np.array([_scipy_fit(tau, xv, s0, 21.5, harmonics)
                       for tau, xv, s0 in zip(taus, xs, starts, strict=True)])
    scipy_s = time.perf_counter() - began
    agree = np.abs(ours.frequency_hz - theirs)
    per_window = hop_s * 1.0  # record seconds each window advances
    ours_rate = len(taus) / ours_s * per_window * 1000.0
    scipy_rate = len(taus) / scipy_s * per_window * 1000.0
    print(f"same {len(taus)} windows ({window_s:g} s, hop {hop_s:g} s): bench "
          f"{len(taus) / ours_s:,.0f} windows/s = {ours_rate:,.0f} record samples/s; "
          f"scipy least_squares {len(taus) / scipy_s:,.0f} windows/s = "
          f"{scipy_rate:,.0f} record samples/s; ratio {scipy_s / ours_s:.1f}x; "
          f"max |f_bench - f_scipy| = {agree.max():.2e} Hz")


if __name__ == "__main__":
    main()
