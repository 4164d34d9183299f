"""Plots of the HTML reports, as PNG bytes (matplotlib's Agg canvas).

Every function takes plain arrays (times in seconds, values in their units) and
returns the PNG image; none reads files, so the HTML writers decide what to plot
and what to do when a signal is missing. Figures are built on
:class:`matplotlib.figure.Figure` with its own Agg canvas (no pyplot state), so
plotting is safe in any thread and never opens a window.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

ArrayLike = npt.ArrayLike

# 8 x 3 in at 100 dpi: readable in a browser column, small enough (tens of kB) that a
# report with a dozen plots stays a few hundred kB.
FIGURE_SIZE_IN = (8.0, 3.0)
DPI = 100


@dataclass(frozen=True)
class FigureImage:
    """One figure of a report: a PNG (or None with the reason it is missing); the HTML
    writers (:mod:`bench.reports.html`) lay them out."""

    section: str  # procedure name, or "" for run-level figures
    caption: str
    png: bytes | None
    note: str = ""


@dataclass(frozen=True)
class Series:
    """One line of a plot."""

    label: str
    time_s: ArrayLike
    values: ArrayLike
    style: str = "-"


@dataclass(frozen=True)
class Band:
    """A tolerance band: ``centre`` +- ``half_width`` (arrays over ``time_s``)."""

    label: str
    time_s: ArrayLike
    centre: ArrayLike
    half_width: ArrayLike


@dataclass(frozen=True)
class Marker:
    """A vertical line at ``time_s`` (e.g. an applied step, a settling time)."""

    label: str
    time_s: float
    colour: str = "tab:red"
    style: str = "--"


@dataclass(frozen=True)
class Panel:
    """One axes: lines, bands and markers with a y label."""

    y_label: str
    series: Sequence[Series] = ()
    bands: Sequence[Band] = ()
    markers: Sequence[Marker] = ()
    title: str = ""
    notes: Sequence[str] = field(default_factory=tuple)


def render_panels(panels: Sequence[Panel], title: str = "",
                  x_label: str = "drive time (s)") -> bytes:
    """Stacked panels sharing the x axis, as PNG bytes."""
    if not panels:
        raise ValueError("expected at least one panel to plot, but got none")
    width, height = FIGURE_SIZE_IN
    figure = Figure(figsize=(width, height * len(panels) * 0.8 + 0.6), dpi=DPI)
    FigureCanvasAgg(figure)
    axes_list = figure.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for axes, panel in zip(axes_list, panels, strict=True):
        _draw_panel(axes, panel)
    axes_list[-1].set_xlabel(x_label)
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


def _draw_panel(axes: Any, panel: Panel) -> None:
    for band in panel.bands:
        t = np.asarray(band.time_s, dtype=float)
        centre = np.broadcast_to(np.asarray(band.centre, dtype=float), t.shape)
        half = np.broadcast_to(np.asarray(band.half_width, dtype=float), t.shape)
        axes.fill_between(t, centre - half, centre + half, color="tab:green", alpha=0.15,
                          step="post", label=band.label, linewidth=0)
    for series in panel.series:
        t = np.asarray(series.time_s, dtype=float)
        v = np.asarray(series.values, dtype=float)
        if t.size:
            axes.plot(t, v, series.style, label=series.label, linewidth=1.0)
    for marker in panel.markers:
        axes.axvline(marker.time_s, color=marker.colour, linestyle=marker.style,
                     linewidth=1.0, label=marker.label)
    axes.set_ylabel(panel.y_label)
    if panel.title:
        axes.set_title(panel.title, fontsize="medium")
    for index, note in enumerate(panel.notes):
        axes.text(0.01, 0.95 - 0.1 * index, note, transform=axes.transAxes, fontsize="small",
                  verticalalignment="top")
    axes.grid(True, alpha=0.3)
    handles, labels = axes.get_legend_handles_labels()
    if handles:
        unique = dict(zip(labels, handles, strict=True))  # one entry per label
        axes.legend(unique.values(), unique.keys(), fontsize="x-small", loc="best")


def placeholder_png(message: str) -> bytes:
    """A small image that says why a plot is missing (keeps the report's layout)."""
    figure = Figure(figsize=(FIGURE_SIZE_IN[0], 0.8), dpi=DPI)
    FigureCanvasAgg(figure)
    figure.text(0.5, 0.5, message, ha="center", va="center", fontsize="medium", wrap=True)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()
