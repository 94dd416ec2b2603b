"""Plotting helpers shared by ``kilnd plot`` and ``kilnd replay --plot``.

matplotlib is an optional dependency (the ``plot`` extra), so it is imported inside the
functions that draw, never at module import. Figures are built with ``matplotlib.figure.Figure``
on an Agg canvas, not with pyplot: no global figure state, no GUI backend picked from the
environment, safe in a headless service or a test.

What the helpers do for every figure:

- :class:`Sources` looks a signal up in one or more recordings (a replay's result first, then
  the recording it came from) and gives the plottable samples: BAD ones and NaN dropped, the
  line broken where the signal has a gap (so a dead thermocouple is not drawn as a straight
  line across its outage), and min/max-decimated to about two points per pixel so a day of 50 Hz
  drive data draws in a second and still shows every spike.
- :func:`time_axis` picks seconds, minutes or hours from the span of the recording.
- :func:`slice_grid` lays out one small axes per kiln slice (one column up to 4 slices, else two)
  with a shared time axis and one legend for the whole figure.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from kilnd.signals.names import slice_numbers
from kilnd.tools.common import ToolError
from kilnd.tools.csv_format import BAD, Recording

__all__ = [
    "PlotError",
    "Sources",
    "TimeAxis",
    "decimate",
    "figure_legend",
    "new_figure",
    "require_matplotlib",
    "save",
    "slice_grid",
    "slices_of",
    "time_axis",
]

MAX_POINTS = 4000  # per line: ~2 per pixel of a 6.5-inch axes at 110 dpi, min and max
GAP_FACTOR = 5.0  # a step longer than this many median intervals breaks the line
DPI = 110


class PlotError(ToolError):
    """Nothing can be drawn, or matplotlib is missing: a user's problem, one line of text."""


def require_matplotlib(what: str = "plotting") -> None:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise PlotError(
            f"{what} needs matplotlib, an optional dependency: pip install -e '.[plot]' (or pip install matplotlib)"
        ) from None


# ---------------------------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------------------------
def decimate(x: np.ndarray, v: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` points: the first and last, and per time bucket its minimum and
    maximum, in time order. ``x`` must be sorted and ``v`` finite."""
    n = len(x)
    if n <= max_points or n < 2 or x[-1] <= x[0]:
        return x, v
    nb = max(1, (max_points - 2) // 2)
    b = np.minimum(((x - x[0]) / (x[-1] - x[0]) * nb).astype(np.int64), nb - 1)
    order = np.lexsort((v, b))  # by bucket, then by value: a bucket's first is its min, last its max
    starts = np.flatnonzero(np.r_[True, b[order][1:] != b[order][:-1]])
    ends = np.r_[starts[1:], n] - 1
    lo, hi = order[starts], order[ends]
    first, second = np.minimum(lo, hi), np.maximum(lo, hi)  # keep the two in time order
    idx = np.unique(np.r_[0, np.column_stack([first, second]).ravel(), n - 1])
    return x[idx], v[idx]


def _break_gaps(x: np.ndarray, v: np.ndarray, gap: float) -> tuple[np.ndarray, np.ndarray]:
    """Insert a NaN where consecutive samples are more than ``gap`` apart (matplotlib breaks there)."""
    at = np.flatnonzero(np.diff(x) > gap) + 1
    if not at.size:
        return x, v
    return np.insert(x, at, np.nan), np.insert(v, at, np.nan)


class Sources:
    """Signals of one or more recordings; a name is taken from the first recording that has it."""

    def __init__(self, *recordings: Recording) -> None:
        self.recordings = [r for r in recordings if r is not None]
        starts = [float(r.t[0]) for r in self.recordings if len(r.t)]
        ends = [float(r.t[-1]) for r in self.recordings if len(r.t)]
        self.t0 = min(starts) if starts else 0.0
        self.span = (max(ends) - self.t0) if ends else 0.0

    def _find(self, name: str) -> Recording | None:
        for r in self.recordings:
            if name in r:
                return r
        return None

    def has(self, name: str) -> bool:
        """True when ``name`` has at least one sample that can be drawn (not bad, finite)."""
        r = self._find(name)
        if r is None:
            return False
        _, v, q = r.samples(name)
        return bool(((q != BAD) & np.isfinite(v)).any())

    def any(self, names: Iterable[str]) -> bool:
        return any(self.has(n) for n in names)

    def series(self, name: str, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """(x in seconds since ``t0`` / ``scale``, value) ready to draw, or two empty arrays."""
        r = self._find(name)
        if r is None:
            return np.empty(0), np.empty(0)
        t, v, q = r.samples(name)
        steps = np.diff(t)
        steps = steps[steps > 0]
        median = float(np.median(steps)) if steps.size else 0.0  # the signal's own interval
        ok = (q != BAD) & np.isfinite(v)
        t, v = t[ok], v[ok]
        if not t.size:
            return np.empty(0), np.empty(0)
        x = (t - self.t0) / scale
        bucket = (x[-1] - x[0]) / max(MAX_POINTS // 2, 1)
        x, v = decimate(x, v)
        # A gap: longer than a few of the signal's intervals (and than a decimation bucket).
        return _break_gaps(x, v, max(GAP_FACTOR * median / scale, 2.5 * bucket, 1e-12))

    def values(self, name: str, both: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, name's value, both's value) at the rows of one recording that carry both, good or
        uncertain (for an observer error against its truth)."""
        r = self._find(name)
        if r is None or both not in r:
            return np.empty(0), np.empty(0), np.empty(0)
        m = r.present(name) & r.present(both)
        a, b = r.values[name][m], r.values[both][m]
        ok = (r.quality[name][m] != BAD) & (r.quality[both][m] != BAD) & np.isfinite(a) & np.isfinite(b)
        return r.t[m][ok], a[ok], b[ok]


def slices_of(rec: Sources, nodes: Iterable[str]) -> list[int]:
    """Slice numbers that have a drawable sample of ``thermal/slice/{n}/{node}`` (or its
    ``sim/`` truth) for any of ``nodes``, in order."""
    names = (name for r in rec.recordings for name in r.signals if rec.has(name))
    return slice_numbers(names, tuple(nodes))


class TimeAxis:
    """Seconds since the start, shown in s, min or h; ``scale`` divides seconds."""

    def __init__(self, span_s: float, t0: float) -> None:
        if span_s <= 180.0:
            self.scale, self.unit = 1.0, "s"
        elif span_s <= 3.0 * 3600.0:
            self.scale, self.unit = 60.0, "min"
        else:
            self.scale, self.unit = 3600.0, "h"
        # Unix seconds (kilnd's own recordings) name the start; other origins just "start".
        start = ""
        if t0 > 1e9:
            start = " " + datetime.fromtimestamp(t0, UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
        self.label = f"time since start{start} ({self.unit})"


def time_axis(src: Sources) -> TimeAxis:
    return TimeAxis(src.span, src.t0)


# ---------------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------------
def new_figure(width: float, height: float):
    """A Figure on an Agg canvas (no pyplot)."""
    require_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def slice_grid(slices: list[int], axis: TimeAxis, ylabel: str):
    """(figure, {slice: axes}): one axes per slice, shared time axis, the lowest of each column
    labelled."""
    ncols = 1 if len(slices) <= 4 else 2
    nrows = math.ceil(len(slices) / ncols)
    fig = new_figure(6.5 * ncols, 1.9 * nrows + 1.2)
    axes = fig.subplots(nrows, ncols, sharex=True, squeeze=False).ravel()
    for k, (ax, n) in enumerate(zip(axes, slices)):
        ax.set_title(f"slice {n}", fontsize=9, loc="left")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if k + ncols >= len(slices):  # the lowest plot of its column
            ax.set_xlabel(axis.label)
            ax.xaxis.set_tick_params(labelbottom=True)
    for ax in axes[len(slices) :]:
        ax.set_visible(False)
    return fig, dict(zip(slices, axes))


def figure_legend(fig, axes: Iterable) -> None:
    """One legend below the axes for every label any of them has."""
    handles: dict = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    if handles:
        fig.legend(
            list(handles.values()), list(handles), loc="outside lower center", ncols=min(len(handles), 4), fontsize=8
        )


def save(fig, path: str | Path, title: str) -> None:
    fig.suptitle(title, fontsize=10)
    fig.savefig(str(path), dpi=DPI)
