"""Live energy plot: kinetic, spring, gravity and total energy against simulated time.

The right axes shows the drift of the total from its first sample, the quantity that
tells at a glance whether an integrator gains energy (unstable) or loses it (damping,
contact, numerical dissipation).  A dashed vertical line marks each live material change
(a new K changes the spring energy of the same state: the step in the curves is that).

Refreshed a few times per second.  A full matplotlib draw (ticks, labels) costs tens of
ms, so the axes limits grow in steps and most refreshes only blit the curves onto a saved
background (matplotlib's blitting pattern); a full draw happens only when a limit changes.
"""
from __future__ import annotations

import math

import matplotlib

matplotlib.use("QtAgg")  # before pyplot is ever imported: this module owns the backend choice

import numpy as np  # noqa: E402
from matplotlib.backends.backend_qtagg import FigureCanvasQTAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

MAX_POINTS = 800  # samples drawn per curve: more than the pixels across only costs time
CURVES = (("kinetic", "#d62728", 1.2), ("spring", "#2ca02c", 1.2), ("gravity", "#1f77b4", 1.2),
          ("total", "#111111", 2.0))


class EnergyPlot(FigureCanvasQTAgg):
    def __init__(self, parent=None):
        # fixed pixel margins, not a layout engine: constrained layout doubles a redraw's cost
        figure = Figure(figsize=(6.0, 2.2), dpi=90)
        _place_axes(figure, 600, 200)
        super().__init__(figure)
        self.setParent(parent)
        self.setMinimumHeight(170)
        self.energy_axes, self.drift_axes = figure.subplots(1, 2, width_ratios=(3, 2))
        self.lines = {}
        for name, color, width in CURVES:
            (self.lines[name],) = self.energy_axes.plot([], [], color=color, lw=width, label=name,
                                                        animated=True)
        (self.drift_line,) = self.drift_axes.plot([], [], color="#111111", lw=1.5, animated=True)
        self.drift_axes.axhline(0.0, color="#999999", lw=0.8)
        ax = self.energy_axes
        ax.set_xlabel("simulated time t (s)")
        ax.set_ylabel("energy (kJ)")
        ax.legend(loc="upper right", fontsize=8, ncol=4, frameon=False)
        self.drift_axes.set_xlabel("simulated time t (s)")
        self.drift_axes.set_ylabel("total − total(0) (J)")
        # large drifts (tens of kJ after a landing) get a x10^n offset, not crowded tick labels
        self.drift_axes.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4), useMathText=True)
        for axes in (self.energy_axes, self.drift_axes):
            axes.grid(alpha=0.3)
            axes.tick_params(labelsize=8)
            axes.xaxis.label.set_size(9)
            axes.yaxis.label.set_size(9)
        self._background = None
        self._stamp = None
        self.marks = ()          # simulated times of the material changes drawn
        self._mark_lines = []
        self.full_draws = 0   # counters, so a test can see that blitting is used
        self.blits = 0
        self.mpl_connect("draw_event", self._on_draw)

    def resizeEvent(self, event):
        _place_axes(self.figure, event.size().width(), event.size().height())
        super().resizeEvent(event)

    def _on_draw(self, _event):
        """After any full draw: keep the background without the curves, then draw them."""
        self._background = self.copy_from_bbox(self.figure.bbox)
        self.full_draws += 1
        self._draw_curves()

    def _draw_curves(self):
        for line in (*self.lines.values(), self.drift_line):
            line.axes.draw_artist(line)

    def _set_marks(self, marks) -> bool:
        """Dashed lines at the material changes' times; True if they changed."""
        marks = tuple(float(t) for t in marks)
        if marks == self.marks:
            return False
        for line in self._mark_lines:
            line.remove()
        self._mark_lines = [axes.axvline(t, color="#7a5ea8", lw=1.0, ls="--")
                            for t in marks for axes in (self.energy_axes, self.drift_axes)]
        self.marks = marks
        return True

    def refresh(self, history, marks=()) -> None:
        """Show an ``EnergyHistory`` and mark the times ``marks`` (s) of material changes;
        cheap when nothing changed or the limits still fit."""
        latest = history.latest()
        marked = self._set_marks(marks)
        stamp = (len(history), latest["time"] if latest else None)
        if stamp == self._stamp and self._background is not None and not marked:
            return
        self._stamp = stamp
        data = history.arrays()
        if len(data["time"]) > MAX_POINTS:
            keep = np.linspace(0, len(data["time"]) - 1, MAX_POINTS).astype(int)
            data = {k: v[keep] for k, v in data.items()}
        t = data["time"]
        for name, _color, _width in CURVES:
            self.lines[name].set_data(t, data[name] / 1e3)
        drift = data["total"] - data["total"][0] if len(t) else t
        self.drift_line.set_data(t, drift)
        if len(t) == 0:
            return
        energies = np.concatenate([data[name] / 1e3 for name, _c, _w in CURVES])
        changed = _fit(self.energy_axes, t, energies, headroom=0.35)  # room for the legend
        changed |= _fit(self.drift_axes, t, drift, headroom=0.1)
        changed |= marked  # the marks are part of the background
        if changed or self._background is None:
            self.draw_idle()  # full draw; _on_draw puts the curves on top
            return
        self.restore_region(self._background)
        self._draw_curves()
        self.blit(self.figure.bbox)
        self.blits += 1


def _place_axes(figure, width: int, height: int) -> None:
    """Margins fixed in pixels (room for tick labels) whatever the dock's size."""
    width, height = max(width, 200), max(height, 100)
    figure.subplots_adjust(left=58 / width, right=1 - 10 / width, bottom=40 / height,
                           top=1 - 20 / height, wspace=75 / (0.5 * width))


def _fit(axes, t, values, headroom: float) -> bool:
    """Grow the limits in steps so that the data fit; True if they changed."""
    t0, t1 = float(t[0]), float(t[-1])
    x0, x1 = axes.get_xlim()
    changed = False
    # refit when the newest sample runs off the right, or the ring buffer dropped a quarter
    if t1 > x1 or t0 < x0 or t0 > x0 + 0.25 * (x1 - x0):
        span = max(t1 - t0, 1e-3)
        axes.set_xlim(t0, t0 + _nice_ceiling(1.25 * span))
        changed = True
    finite = values[np.isfinite(values)]
    if len(finite):
        low, high = float(finite.min()), float(finite.max())
        y0, y1 = axes.get_ylim()
        room = y1 - y0
        # refit when outside, or when the data shrank to under a fifth of the range
        if low < y0 or high > y1 or (high - low) < 0.2 * room:
            pad = max(high - low, abs(high) * 1e-3, 1e-6)
            # a quarter extra beyond the data: a steadily growing curve refits now and then
            axes.set_ylim(low - 0.15 * pad, high + (0.25 + headroom) * pad)
            changed = True
    return changed


def _nice_ceiling(value: float) -> float:
    """The smallest of 1, 2, 5 times a power of ten that is >= value."""
    exponent = math.floor(math.log10(value))
    for mantissa in (1.0, 2.0, 5.0, 10.0):
        candidate = mantissa * 10 ** exponent
        if candidate >= value * (1 - 1e-12):
            return candidate
    return 10.0 ** (exponent + 1)
