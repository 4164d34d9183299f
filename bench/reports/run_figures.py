"""What the HTML reports plot, per procedure, from a recording's decoded windows.

For each procedure of the run record (its window in the recording, as the scorer
sees it: :class:`procedures.window.ProcedureWindow`):

1. force waveform around each step (or the whole window when nothing steps), with
   the commanded envelope +-A*(t) and the applied times of the commands;
2. amplitude, phase and frequency estimates (sliding IEEE 1057 sine fits,
   :func:`procedures.windowed_fit.sliding_sine_fit`) with the tolerance band
   around the commanded value and markers at the applied step and at the
   measured settling time;
3. speed difference and position difference of the two sides.

Every figure degrades on its own: a missing signal or a failing fit gives a
figure without image and the reason, never an exception. ``overlay_figures``
draws baseline and candidate estimates on the same axes for ``bench compare``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from bench.recording.reader import Recording
from bench.reports.plots import Band, FigureImage, Marker, Panel, Series, render_panels
from bench.run_record import ProcedureRecord, RunRecord
from procedures.scoring import RecordingData
from procedures.spec import load_spec
from procedures.window import ProcedureWindow
from procedures.windowed_fit import sliding_sine_fit

US_PER_S = 1_000_000
# Estimator windows of the plots: the scorer's default window (procedures/spec_rules.py,
# 0.1 s, about 2 periods at 21.5 Hz, short enough to follow a 0.5 s settling) so the
# curves look like what was judged; a 10 ms hop resolves the 0.5 s settling limit
# 50-fold at half the scorer's cost. The verdicts come from the spec's own windows.
PLOT_WINDOW_S = 0.1
PLOT_HOP_S = 0.01
PLOT_HARMONICS = (2, 3)
# How much of the force waveform to show around a step: 0.3 s before (the steady
# state it leaves) and 1.0 s after (twice the 0.5 s settling limit of Table 4).
BEFORE_STEP_S = 0.3
AFTER_STEP_S = 1.0
# Table 4 tolerances used for the bands when the record has no such measurement:
# amplitude and phase steady-state error 5 %, frequency error 0.1 %.
DEFAULT_TOLERANCE_PERCENT = {"amplitude": 5.0, "phase": 5.0, "frequency": 0.1}
# A 5 % phase error is read as 5 % of the 180 deg phase step (the Table 4 step).
PHASE_PERCENT_BASE_DEG = 180.0

WindowSource = Callable[[Recording, RunRecord], dict[str, ProcedureWindow]]


def run_figures(record: RunRecord, recording: Recording) -> list[FigureImage]:
    """All figures of a run report (empty when the windows cannot be read)."""
    try:
        windows = procedure_windows(recording, record)
    except Exception as exc:  # degrade: the report is still written, without plots
        return [FigureImage("", "plots", None, f"the recording's windows cannot be read: "
                                               f"{_one_line(exc)}")]
    figures: list[FigureImage] = []
    for procedure in record.procedures:
        window = windows.get(procedure.name)
        if window is None:
            figures.append(FigureImage(procedure.name, "plots", None,
                                       "the procedure is not in the recording"))
            continue
        figures.append(_guarded(procedure.name, "force and commanded envelope",
                                partial(force_png, window)))
        figures.append(_guarded(procedure.name, "amplitude, phase and frequency estimates",
                                partial(estimates_png, window, procedure, record.spec_path)))
        figures.append(_guarded(procedure.name, "speed and position difference of the sides",
                                partial(sides_png, window)))
    return figures


def procedure_windows(recording: Recording, record: RunRecord) -> dict[str, ProcedureWindow]:
    """The decoded window of each procedure of the recording, by procedure name."""
    data = RecordingData.load(recording)
    events = list(data.events)
    windows: dict[str, ProcedureWindow] = {}
    for index, start in enumerate(events):
        if start.kind != "procedure_start" or start.drive_time_us is None:
            continue
        name = str(start.fields.get("procedure", ""))
        end = next((e for e in events[index + 1:] if e.kind == "procedure_end"
                    and e.fields.get("procedure") == name), None)
        end_us = end.drive_time_us if end is not None else None
        if end_us is None:  # an aborted procedure: up to the last force sample
            times = data.force.time_us
            end_us = int(times[-1]) if times.size else int(start.drive_time_us)
        windows.setdefault(name, data.window(
            name, start.fields.get("parameters") or {}, int(start.drive_time_us), int(end_us),
            end is not None, ""))
    return windows


# ---- the three figures --------------------------------------------------------------------


def force_png(window: ProcedureWindow) -> bytes:
    t_us, force = np.asarray(window.force_time_us), np.asarray(window.force_n)
    if t_us.size == 0:
        raise LookupError("no force telemetry in the window")
    applied = _applied_times(window)
    spans = _spans_around(applied, window) or [(int(t_us[0]), int(t_us[-1]))]
    panels = []
    for start, end in spans:
        keep = (t_us >= start) & (t_us <= end)
        t = t_us[keep] / US_PER_S
        series = [Series("force", t, force[keep])]
        if window.reference:
            envelope = window.reference.amplitude_n(t_us[keep])
            series += [Series("commanded envelope", t, envelope, "k--"),
                       Series("commanded envelope", t, -envelope, "k--")]
        markers = [Marker("applied", a / US_PER_S) for a in applied if start <= a <= end]
        panels.append(Panel("force (N)", series=series, markers=markers))
    return render_panels(panels, f"{window.procedure}: force")


def estimates_png(window: ProcedureWindow, procedure: ProcedureRecord,
                  spec_path: str = "") -> bytes:
    fits = window_fits(window)
    ok = np.asarray(fits.ok)
    if not np.any(ok):
        raise LookupError(fits.problems() or "no usable analysis window")
    centres = np.asarray(fits.center_us)[ok]
    t = centres / US_PER_S
    amplitude_target = window.reference.amplitude_n(centres)
    frequency_target = window.reference.frequency_hz(centres)
    tolerance = _tolerances(procedure)
    settle_band = _settling_band(procedure, spec_path)
    metric = procedure.name.removesuffix("_step")

    def half_width(name: str, relative_to: Any) -> Any:
        if metric == name and settle_band is not None:
            return np.full(np.shape(relative_to), settle_band)
        return np.abs(relative_to) * tolerance[name] / 100.0

    def label(name: str) -> str:
        if metric == name and settle_band is not None:
            return f"settling band ±{settle_band:.3g}"
        return f"±{tolerance[name]:g} %"

    markers = [Marker("applied", a / US_PER_S) for a in _applied_times(window)]
    markers += [Marker("settled", s / US_PER_S, "tab:green", ":")
                for s in _settled_times(window, procedure)]
    phase_base = np.full(t.shape, PHASE_PERCENT_BASE_DEG)
    panels = [
        Panel("amplitude (N)",
              series=[Series("estimate", t, np.asarray(fits.amplitude)[ok]),
                      Series("commanded", t, amplitude_target, "k--")],
              bands=[Band(label("amplitude"), t, amplitude_target,
                          half_width("amplitude", amplitude_target))],
              markers=markers),
        Panel("phase error (deg)",
              series=[Series("estimate", t, np.degrees(np.asarray(fits.phase_rad)[ok]))],
              bands=[Band(label("phase"), t, 0.0, half_width("phase", phase_base))],
              markers=markers),
        Panel("frequency (Hz)",
              series=[Series("estimate", t, np.asarray(fits.frequency_hz)[ok]),
                      Series("commanded", t, frequency_target, "k--")],
              bands=[Band(label("frequency"), t, frequency_target,
                          half_width("frequency", frequency_target))],
              markers=markers),
    ]
    return render_panels(panels, f"{window.procedure}: sine-fit estimates "
                                 f"({PLOT_WINDOW_S:g} s windows)")


def sides_png(window: ProcedureWindow) -> bytes:
    panels = []
    speed_t = np.asarray(window.speed_time_us)
    if speed_t.size:
        panels.append(Panel("speed 1 - 2 (rpm)", series=[Series(
            "speed difference", speed_t / US_PER_S,
            np.asarray(window.speed1_rpm) - np.asarray(window.speed2_rpm))]))
    position_t = np.asarray(window.position_time_us)
    if position_t.size:
        raw = np.asarray(window.position1_deg) - np.asarray(window.position2_deg)
        difference = (raw + 180.0) % 360.0 - 180.0  # encoder angles wrap at 360 deg
        panels.append(Panel("position 1 - 2 (deg)", series=[Series(
            "position difference", position_t / US_PER_S, difference)]))
    if not panels:
        raise LookupError("no speed or position telemetry in the window")
    return render_panels(panels, f"{window.procedure}: the two sides")


# ---- compare overlays ---------------------------------------------------------------------


def overlay_figures(comparison: Any) -> list[FigureImage]:
    """Baseline vs candidate force amplitude and phase estimates, per procedure.

    Uses the first run of each side whose recording file still exists; time is
    measured from each procedure's start so the two builds line up.
    """
    sides = {"baseline": comparison.baseline, "candidate": comparison.candidate}
    windows: dict[str, dict[str, Any]] = {}
    notes: list[str] = []
    for label, records in sides.items():
        found = _first_windows(records)
        if found is None:
            notes.append(f"no readable {label} recording")
        else:
            windows[label] = found
    if notes:
        return [FigureImage("", "overlaid estimates", None, "; ".join(notes))]
    names = [n for n in windows["baseline"] if n in windows["candidate"]]
    return [_guarded(name, "amplitude and phase estimates, baseline vs candidate",
                     partial(overlay_png, name, windows["baseline"][name],
                             windows["candidate"][name]))
            for name in names]


def overlay_png(name: str, baseline: Any, candidate: Any) -> bytes:
    amplitude: list[Any] = []
    phase: list[Any] = []
    for label, window, style in (("baseline", baseline, "-"), ("candidate", candidate, "--")):
        fits = window_fits(window)
        ok = np.asarray(fits.ok)
        t = (np.asarray(fits.center_us)[ok] - int(window.start_us)) / US_PER_S
        amplitude.append(Series(label, t, np.asarray(fits.amplitude)[ok], style))
        phase.append(Series(label, t, np.degrees(np.asarray(fits.phase_rad)[ok]), style))
    return render_panels([Panel("amplitude (N)", series=amplitude),
                          Panel("phase error (deg)", series=phase)],
                         f"{name}: baseline vs candidate",
                         x_label="time from procedure start (s)")


def _first_windows(records: Iterable[RunRecord]) -> dict[str, ProcedureWindow] | None:
    for record in records:
        path = Path(record.recording_path) if record.recording_path else None
        if path is None or not path.is_file():
            continue
        try:
            with Recording.open(path) as recording:
                return procedure_windows(recording, record)
        except Exception:  # an unreadable file: try the next repeat
            continue
    return None


# ---- helpers ------------------------------------------------------------------------------


def window_fits(window: ProcedureWindow) -> Any:
    if not window.reference:
        raise LookupError("no applied force command, so no reference to fit against")
    return sliding_sine_fit(window.force_time_us, window.force_n, window_s=PLOT_WINDOW_S,
                            hop_s=PLOT_HOP_S, reference=window.reference.phase_rad,
                            harmonics=PLOT_HARMONICS, start_us=int(window.start_us),
                            end_us=int(window.end_us) if window.end_us is not None else None)


def _applied_times(window: ProcedureWindow) -> list[int]:
    inside = [c.applied_us for c in window.commands if c.applied and c.applied_us is not None]
    return sorted({int(a) for a in inside})


def _spans_around(applied: Sequence[int], window: ProcedureWindow) -> list[tuple[int, int]]:
    """Force spans around each applied command after the first (the steps)."""
    steps = applied[1:] if len(applied) > 1 else []
    end = int(window.end_us) if window.end_us is not None else None
    spans = []
    for at in steps:
        hi = at + int(AFTER_STEP_S * US_PER_S)
        spans.append((at - int(BEFORE_STEP_S * US_PER_S), min(hi, end) if end else hi))
    return spans


def _settled_times(window: ProcedureWindow, procedure: ProcedureRecord) -> list[int]:
    """Drive times at which a settling time says the metric entered its band."""
    steps = _applied_times(window)[1:]
    out = []
    for m in procedure.measurements:
        if m.name != "settling_time" or m.value is None:
            continue
        if "entered_us" in m.details:
            out.append(int(m.details["entered_us"]))
        elif steps:
            out.append(int(steps[-1] + m.value * US_PER_S))
    return out


def _settling_band(procedure: ProcedureRecord, spec_path: str = "") -> float | None:
    """The settling band half-width (in the metric's unit): from the scorer's details,
    else from the spec the run was scored against (when that file is readable)."""
    for m in procedure.measurements:
        if m.name == "settling_time" and "band_half_width" in m.details:
            return float(m.details["band_half_width"])
    if not any(m.name == "settling_time" for m in procedure.measurements):
        return None
    try:
        entry = load_spec(spec_path or None).measurement(procedure.name, "settling_time")
    except Exception:  # no readable spec: the plot falls back to the tolerance band
        return None
    band = getattr(entry, "band", None)
    return None if band is None else float(band.half_width)


def _tolerances(procedure: ProcedureRecord) -> dict[str, float]:
    tolerance = dict(DEFAULT_TOLERANCE_PERCENT)
    for metric in tolerance:
        for m in procedure.measurements:
            if m.name == f"{metric}_error" and m.unit == "%":
                bounds = [abs(b) for b in (m.limit_low, m.limit_high) if b is not None]
                if bounds:
                    tolerance[metric] = max(bounds)
    return tolerance


def _guarded(section: str, caption: str, make: Callable[[], bytes]) -> FigureImage:
    try:
        return FigureImage(section, caption, make())
    except Exception as exc:  # one figure failing never breaks the report
        return FigureImage(section, caption, None, _one_line(exc))


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
