"""IEEE Std 1057 sine fits, batched over many windows at once (numpy, no per-sample loops).

Model of one window, with ``tau = t - t_center`` in seconds::

    x(tau) = a cos(w tau) + b sin(w tau) + c + sum_h [a_h cos(h w tau) + b_h sin(h w tau)]
           = A cos(w tau + theta) + c + harmonics,   A = hypot(a, b),  theta = atan2(-b, a)

* three-parameter fit (IEEE 1057, 4.1.3.1): ``w`` known, ``a, b, c`` (and the optional
  harmonic terms) by linear least squares;
* four-parameter fit (IEEE 1057, 4.1.3.3): start from the three-parameter fit at the
  initial frequency, then Gauss-Newton on ``a, b, c, w`` (plus harmonics): each step
  solves the model linearised in ``w`` (the ``w`` column is ``tau (-a sin + b cos)`` plus
  the harmonics' terms) for the new linear parameters and the frequency increment.

The optional harmonic terms (nuisance parameters) are an extension of the standard fit:
gear backlash makes 2nd and 3rd harmonics of a few per cent, and in windows of a few
periods they leak into the fundamental's estimates unless they are modelled.

Samples need not be uniform: windows are padded to a common length and a mask
removes the padding, so dropped frames just leave fewer rows in the least-squares
problem.

Outlier rejection (an extension; ``max_outliers`` > 0): no single sample may decide a
window's estimates. A sample that passes every plausibility check of the link
(drivers/plausibility.py) can still be wrong (a forged frame within the physical
bounds): it pulls the least-squares fit by about 2 |error| / n and can push one window
out of a settling band. After the fit, the sample whose residual stands out most from
its neighbours' (the spike ``d = r_i - mean(r_i-1, r_i+1)``) is left out and the window
refitted, while that spike exceeds :data:`OUTLIER_SPIKE_SIGMAS` robust standard
deviations of the window's spikes (1.4826 x their median magnitude) and is at least
:data:`OUTLIER_ISOLATION` times the difference of the neighbours' residuals (an isolated
sample; at a step or a fast transient in the residuals the neighbours disagree by twice
the spike, and the sample is kept), up to ``max_outliers`` samples per window.
A window without such a sample is fitted exactly as without the option (bit-identical);
``BatchFit.rejected`` marks the samples left out.

Uncertainty model (standard uncertainties, coverage k = 1; callers expand with k = 2):
the parameter covariance is ``s^2 (J^T J)^-1`` with ``s^2 = RSS / (n - p)`` from the
residuals of the window and ``J`` the Jacobian at the solution. This assumes white
residuals; unmodelled harmonics or drifts inflate ``s`` and so widen the uncertainty,
which is the conservative direction. Amplitude and phase uncertainties follow from
(a, b) by first-order propagation.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

TWO_PI = 2.0 * math.pi
# Gauss-Newton stops when the frequency step moves the phase at the window edge by less
# than this (rad): far below any phase resolution the bench reports (1e-3 deg ~ 2e-5 rad).
# GN converges quadratically on clean windows (3-5 steps) but only linearly where the model
# does not fit (a window straddling a step), hence the generous iteration cap.
PHASE_STEP_TOLERANCE_RAD = 1e-7
DEFAULT_MAX_ITERATIONS = 30
# Outlier rejection (see the module docstring). 8 robust sigmas: white noise never gets
# there (~1e-15 per sample); a sample just below it moves a 100-sample window's amplitude
# by < 0.2 sigma of the noise. Isolation 1.5: around a spike the neighbours agree (within
# the noise), around a step in the residuals they differ by twice the spike (ratio 0.5).
OUTLIER_SPIKE_SIGMAS = 60.0
OUTLIER_ISOLATION = 1.5
MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class BatchFit:
    """Fits of ``B`` windows; every field is an array of length ``B``.

    ``phase_rad`` is theta at tau = 0 (the window's reference time), in (-pi, pi].
    ``*_u`` are standard uncertainties (k = 1). ``converged`` is False where the
    Gauss-Newton iteration did not converge or the result is not finite.
    """

    amplitude: FloatArray
    phase_rad: FloatArray
    frequency_hz: FloatArray
    offset: FloatArray
    residual_rms: FloatArray
    amplitude_u: FloatArray
    phase_u_rad: FloatArray
    frequency_u_hz: FloatArray
    offset_u: FloatArray
    n_samples: IntArray
    iterations: IntArray
    converged: BoolArray
    rejected: BoolArray | None = None  # (B, L): samples left out as outliers (max_outliers)


def _design(
    tau: FloatArray, w: FloatArray, omega: FloatArray, harmonics: tuple[int, ...],
    lin: FloatArray | None = None,
) -> FloatArray:
    """Design matrices (B, p, L): rows cos, sin, 1, harmonic (cos, sin) pairs and, given the
    current linear parameters ``lin``, the frequency column of the Gauss-Newton step.

    Padded samples have ``w = 0`` and ``tau = 0``; because ``w`` is 0 or 1, masking the
    fundamental also masks every harmonic built from it by the angle-addition recurrence.
    """
    nb, nl = tau.shape
    p_lin = 3 + 2 * len(harmonics)
    jac = np.empty((nb, p_lin + (1 if lin is not None else 0), nl))
    arg = tau * omega[:, None]
    c1 = np.cos(arg)
    c1 *= w
    s1 = np.sin(arg)
    s1 *= w
    jac[:, 0], jac[:, 1], jac[:, 2] = c1, s1, w
    dsum = None
    if lin is not None:
        dsum = b_col(lin, 1) * c1 - b_col(lin, 0) * s1
    if harmonics:
        ch, sh = c1, s1
        row = 3
        for h in range(2, max(harmonics) + 1):  # no extra trig calls
            ch, sh = ch * c1 - sh * s1, sh * c1 + ch * s1
            if h in harmonics:
                jac[:, row], jac[:, row + 1] = ch, sh
                if dsum is not None:
                    dsum += h * (b_col(lin, row + 1) * ch - b_col(lin, row) * sh)
                row += 2
    if dsum is not None:
        jac[:, -1] = dsum * tau
    return jac


def b_col(lin: FloatArray | None, k: int) -> FloatArray:
    """Parameter ``k`` of every window as a column (B, 1) for broadcasting."""
    assert lin is not None
    return lin[:, k, None]


def _solve(jac: FloatArray, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Least-squares solution of masked systems: parameters, (J^T J)^-1 and residuals.

    ``jac`` is (B, p, L) with padded samples zeroed; columns are equilibrated (Jacobi
    scaling) before inverting so the frequency column's scale does not matter.
    """
    gram = np.matmul(jac, jac.transpose(0, 2, 1))
    rhs = np.matmul(jac, x[:, :, None])[:, :, 0]
    diag = np.sqrt(np.einsum("bpp->bp", gram))
    diag = np.where(diag > 0.0, diag, 1.0)
    outer = diag[:, :, None] * diag[:, None, :]
    eye = np.eye(gram.shape[-1])
    try:
        inv_scaled = np.linalg.inv(gram / outer + 1e-14 * eye)
    except np.linalg.LinAlgError:  # a singular window (e.g. all padding): pseudo-inverse
        inv_scaled = np.linalg.pinv(gram / outer)
    inv = inv_scaled / outer
    params = np.matmul(inv, rhs[:, :, None])[:, :, 0]
    resid = x - np.matmul(params[:, None, :], jac)[:, 0, :]
    return params, inv, resid


def fit_batch(
    tau_s: FloatArray,
    values: FloatArray,
    mask: BoolArray,
    initial_frequency_hz: FloatArray,
    *,
    harmonics: tuple[int, ...] = (),
    four_parameter: bool = True,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    max_frequency_shift_hz: FloatArray | float | None = None,
    max_outliers: int = 0,
) -> BatchFit:
    """Sine fits of ``B`` windows given as padded (B, L) arrays.

    ``tau_s`` are sample times relative to each window's reference time, ``mask``
    marks real samples (padding is False), ``initial_frequency_hz`` (B,) is the
    frequency of the three-parameter start (the commanded frequency, an FFT peak ...).
    A four-parameter fit whose frequency moves more than ``max_frequency_shift_hz``
    from its start (default: 1 / window span) is reported as not converged. With
    ``max_outliers`` > 0, up to that many isolated outlying samples per window are left
    out and the window refitted (module docstring); ``rejected`` marks them.
    """
    m = np.asarray(mask, dtype=bool)
    shift = (None if max_frequency_shift_hz is None else np.broadcast_to(
        np.asarray(max_frequency_shift_hz, dtype=np.float64), m.shape[:1]))
    tau = np.asarray(tau_s, dtype=np.float64)
    x = np.asarray(values, dtype=np.float64)
    f0 = np.asarray(initial_frequency_hz, dtype=np.float64).reshape(m.shape[0])

    def fit_windows(rows: IntArray | slice, keep: BoolArray) -> tuple[BatchFit, FloatArray]:
        return _fit_batch(tau[rows], x[rows], keep, f0[rows], harmonics=harmonics,
                          four_parameter=four_parameter, max_iterations=max_iterations,
                          max_frequency_shift_hz=None if shift is None else shift[rows])

    fit, resid = fit_windows(slice(None), m)
    if max_outliers <= 0:
        return fit
    rejected = np.zeros(m.shape, dtype=bool)
    for _ in range(max_outliers):
        window, lane = _isolated_outliers(resid, m & ~rejected, fit.n_samples > 8)
        if window.size == 0:
            break
        rejected[window, lane] = True
        sub, sub_resid = fit_windows(window, m[window] & ~rejected[window])
        fit = _replace_windows(fit, window, sub)
        resid[window] = sub_resid
    return dataclasses.replace(fit, rejected=rejected)


def _isolated_outliers(resid: FloatArray, mask: BoolArray, eligible: BoolArray
                       ) -> tuple[IntArray, IntArray]:
    """(window, lane) of the most isolated outlying sample of each window that has one.

    Spike of a sample: its residual minus the mean of its two neighbours' (the first and
    last sample: minus its one neighbour's); it is isolated when the neighbours agree
    with each other (the difference of the two, or of the one and the next) to well
    within the spike: a step or a smooth transient in the residuals is not.
    """
    nb, nl = resid.shape
    rows = np.arange(nb)[:, None]
    prev = _neighbour(mask, -1)
    nxt = _neighbour(mask, +1)
    prev2 = np.take_along_axis(prev, np.maximum(prev, 0), axis=1)
    prev2 = np.where(prev >= 0, prev2, -1)
    nxt2 = np.take_along_axis(nxt, np.minimum(nxt, nl - 1), axis=1)
    nxt2 = np.where(nxt < nl, nxt2, nl)

    def at(index: IntArray) -> FloatArray:
        return np.asarray(resid[rows, np.clip(index, 0, nl - 1)])

    has_prev, has_next = prev >= 0, nxt < nl
    both = has_prev & has_next
    spike = np.where(both, resid - (at(prev) + at(nxt)) / 2.0,
                     np.where(has_next, resid - at(nxt), resid - at(prev)))
    agree = np.where(both, at(prev) - at(nxt),
                     np.where(has_next, np.where(nxt2 < nl, at(nxt) - at(nxt2), np.inf),
                              np.where(prev2 >= 0, at(prev) - at(prev2), np.inf)))
    spike = np.where(mask & (has_prev | has_next), np.abs(spike), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows: no candidate
        scale = MAD_TO_SIGMA * np.nanmedian(spike, axis=1)
    # candidates: isolated samples only (next to a spike, a neighbour's one-sided spike is
    # as large, but its own neighbours disagree by as much)
    isolated = np.nan_to_num(np.where(spike >= OUTLIER_ISOLATION * np.abs(agree), spike, -1.0),
                             nan=-1.0)
    lane = np.argmax(isolated, axis=1)
    top = isolated[rows[:, 0], lane]
    outlier = eligible & np.isfinite(scale) & (top > OUTLIER_SPIKE_SIGMAS * scale)
    window = np.flatnonzero(outlier)
    return window, lane[window]


def _neighbour(mask: BoolArray, direction: int) -> IntArray:
    """Lane of the nearest real sample before (-1) or after (+1) each lane; -1 / L if none."""
    nb, nl = mask.shape
    lanes = np.broadcast_to(np.arange(nl), (nb, nl))
    out = np.full((nb, nl), -1 if direction < 0 else nl, dtype=np.int64)
    if direction < 0:
        seen = np.maximum.accumulate(np.where(mask, lanes, -1), axis=1)
        out[:, 1:] = seen[:, :-1]
    else:
        seen = np.minimum.accumulate(np.where(mask, lanes, nl)[:, ::-1], axis=1)[:, ::-1]
        out[:, :-1] = seen[:, 1:]
    return out


def _replace_windows(fit: BatchFit, window: IntArray, sub: BatchFit) -> BatchFit:
    """``fit`` with the windows ``window`` taken from ``sub`` (fitted in that order)."""
    out: dict[str, FloatArray] = {}
    for item in dataclasses.fields(fit):
        if item.name == "rejected":
            continue
        column = np.array(getattr(fit, item.name), copy=True)
        column[window] = getattr(sub, item.name)
        out[item.name] = column
    return BatchFit(**out)  # type: ignore[arg-type]


def _fit_batch(
    tau: FloatArray,
    x: FloatArray,
    m: BoolArray,
    initial_frequency_hz: FloatArray,
    *,
    harmonics: tuple[int, ...],
    four_parameter: bool,
    max_iterations: int,
    max_frequency_shift_hz: FloatArray | None,
) -> tuple[BatchFit, FloatArray]:
    """:func:`fit_batch` without outlier rejection; also returns the residuals (B, L)."""
    nb = tau.shape[0]
    harmonics = tuple(sorted({int(h) for h in harmonics if int(h) >= 2}))
    w = m.astype(np.float64)
    xw = np.where(m, x, 0.0)
    tau = np.where(m, tau, 0.0)
    omega0 = TWO_PI * np.asarray(initial_frequency_hz, dtype=np.float64).reshape(nb)
    n = m.sum(axis=1).astype(np.int64)
    span = np.where(m, tau, np.inf).min(axis=1), np.where(m, tau, -np.inf).max(axis=1)
    width = np.maximum(span[1] - span[0], 1e-6)
    half = np.maximum(np.abs(span[0]), np.abs(span[1]))
    half = np.where(np.isfinite(half), half, 0.0)
    if max_frequency_shift_hz is None:
        max_shift = 1.0 / width
    else:
        max_shift = np.broadcast_to(np.asarray(max_frequency_shift_hz, dtype=np.float64), (nb,))

    lin, inv, resid = _solve(_design(tau, w, omega0, harmonics), xw)
    omega = omega0.copy()
    iterations = np.zeros(nb, dtype=np.int64)
    converged = np.ones(nb, dtype=bool)
    p_lin = lin.shape[-1]
    if four_parameter:
        converged[:] = False
        inv = np.zeros((nb, p_lin + 1, p_lin + 1))
        active = np.arange(nb)
        step_limit = math.pi / width  # at most half a cycle of drift across the window
        for _ in range(max_iterations):
            if active.size == 0:
                break
            t_a, om = tau[active], omega[active]
            jac = _design(t_a, w[active], om, harmonics, lin[active])
            sol, inv_a, resid_a = _solve(jac, xw[active])
            domega = np.clip(sol[:, -1], -step_limit[active], step_limit[active])
            omega[active] = om + domega
            lin[active] = sol[:, :-1]
            inv[active] = inv_a
            resid[active] = resid_a
            iterations[active] += 1
            done = np.abs(domega) * half[active] < PHASE_STEP_TOLERANCE_RAD
            converged[active[done]] = True
            active = active[~done]
        # the last step's linear parameters belong to the model at the pre-step omega; at
        # convergence the difference is below PHASE_STEP_TOLERANCE_RAD and is ignored.

    dof = np.maximum(n - inv.shape[-1], 1)
    rss = np.einsum("bl,bl->b", resid, resid)
    s2 = rss / dof
    var = np.einsum("bpp->bp", inv) * s2[:, None]
    a, b = lin[:, 0], lin[:, 1]
    amp = np.hypot(a, b)
    safe = np.where(amp > 0.0, amp, 1.0)
    cov_ab = inv[:, 0, 1] * s2
    amp_var = (a * a * var[:, 0] + b * b * var[:, 1] + 2.0 * a * b * cov_ab) / safe**2
    ph_var = (b * b * var[:, 0] + a * a * var[:, 1] - 2.0 * a * b * cov_ab) / safe**4
    freq = omega / TWO_PI
    freq_u = np.sqrt(var[:, -1]) / TWO_PI if four_parameter else np.zeros(nb)
    if four_parameter:
        converged &= np.abs(freq - omega0 / TWO_PI) <= max_shift
    enough = n > inv.shape[-1]
    finite = np.isfinite(amp) & np.isfinite(freq) & np.isfinite(rss)
    return BatchFit(
        amplitude=amp,
        phase_rad=np.arctan2(-b, a),
        frequency_hz=freq,
        offset=lin[:, 2],
        residual_rms=np.sqrt(rss / np.maximum(n, 1)),
        amplitude_u=np.sqrt(np.maximum(amp_var, 0.0)),
        phase_u_rad=np.sqrt(np.maximum(ph_var, 0.0)),
        frequency_u_hz=freq_u,
        offset_u=np.sqrt(np.maximum(var[:, 2], 0.0)),
        n_samples=n,
        iterations=iterations,
        converged=converged & enough & finite,
    ), np.where(m, resid, 0.0)


@dataclass(frozen=True)
class SineFit:
    """One sine fit of a whole record (see :func:`sine_fit`)."""

    amplitude: float
    phase_rad: float  # theta at the reference time
    frequency_hz: float
    offset: float
    residual_rms: float
    amplitude_u: float  # standard uncertainties (k = 1)
    phase_u_rad: float
    frequency_u_hz: float
    offset_u: float
    n_samples: int
    iterations: int
    converged: bool


def sine_fit(
    time_us: npt.ArrayLike,
    values: npt.ArrayLike,
    initial_frequency_hz: float,
    *,
    reference_time_us: int | None = None,
    harmonics: tuple[int, ...] = (),
    four_parameter: bool = True,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
) -> SineFit:
    """Fit one record; the phase is theta at ``reference_time_us`` (default: mid-record).

    Non-finite samples are ignored. Times are drive times in integer microseconds.
    """
    t = np.asarray(time_us, dtype=np.int64)
    x = np.asarray(values, dtype=np.float64)
    keep = np.isfinite(x)
    t, x = t[keep], x[keep]
    if t.size == 0:
        ref = 0
    elif reference_time_us is None:
        ref = int((int(t.min()) + int(t.max())) // 2)
    else:
        ref = int(reference_time_us)
    tau = ((t - ref) / 1e6)[None, :]
    fit = fit_batch(tau, x[None, :], np.ones_like(tau, dtype=bool),
                    np.array([initial_frequency_hz], dtype=np.float64),
                    harmonics=harmonics, four_parameter=four_parameter,
                    max_iterations=max_iterations)
    return SineFit(
        amplitude=float(fit.amplitude[0]), phase_rad=float(fit.phase_rad[0]),
        frequency_hz=float(fit.frequency_hz[0]), offset=float(fit.offset[0]),
        residual_rms=float(fit.residual_rms[0]), amplitude_u=float(fit.amplitude_u[0]),
        phase_u_rad=float(fit.phase_u_rad[0]), frequency_u_hz=float(fit.frequency_u_hz[0]),
        offset_u=float(fit.offset_u[0]), n_samples=int(fit.n_samples[0]),
        iterations=int(fit.iterations[0]), converged=bool(fit.converged[0]),
    )
