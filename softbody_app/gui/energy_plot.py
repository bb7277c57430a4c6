"""Live energy plot: kinetic, spring, gravity and total energy against simulated time.

The lower axes shows the drift of the total from its first sample, the quantity that
tells at a glance whether an integrator gains energy (unstable) or loses it (damping,
contact, numerical dissipation).  Redrawn a few times per second, not every frame.
"""
from __future__ import annotations

import matplotlib

matplotlib.use("QtAgg")  # before pyplot is ever imported: this module owns the backend choice

from matplotlib.backends.backend_qtagg import FigureCanvasQTAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
import numpy as np  # noqa: E402

MAX_POINTS = 800  # samples drawn per curve

CURVES = (("kinetic", "#d62728", 1.2), ("spring", "#2ca02c", 1.2), ("gravity", "#1f77b4", 1.2),
          ("total", "#111111", 2.0))


class EnergyPlot(FigureCanvasQTAgg):
    def __init__(self, parent=None):
        # fixed margins, not a layout engine: constrained layout doubles the cost of a redraw
        figure = Figure(figsize=(6.0, 2.2), dpi=90)
        self._place_axes_margins(figure, 600, 200)
        super().__init__(figure)
        self.setParent(parent)
        self.setMinimumHeight(170)
        self.energy_axes, self.drift_axes = figure.subplots(1, 2, width_ratios=(3, 2))
        self.lines = {}
        for name, color, width in CURVES:
            (self.lines[name],) = self.energy_axes.plot([], [], color=color, lw=width, label=name)
        (self.drift_line,) = self.drift_axes.plot([], [], color="#111111", lw=1.5)
        self.drift_axes.axhline(0.0, color="#999999", lw=0.8)
        ax = self.energy_axes
        ax.set_xlabel("simulated time t (s)")
        ax.set_ylabel("energy (kJ)")
        ax.legend(loc="upper right", fontsize=8, ncol=4, frameon=False)
        ax.grid(alpha=0.3)
        self.drift_axes.set_xlabel("simulated time t (s)")
        self.drift_axes.set_ylabel("total − total(0) (J)")
        self.drift_axes.grid(alpha=0.3)
        for axes in (self.energy_axes, self.drift_axes):
            axes.tick_params(labelsize=8)
            axes.xaxis.label.set_size(9)
            axes.yaxis.label.set_size(9)
        self._shown = -1

    @staticmethod
    def _place_axes_margins(figure, width: int, height: int) -> None:
        """Margins fixed in pixels (room for tick labels) whatever the dock's size."""
        width, height = max(width, 200), max(height, 100)
        figure.subplots_adjust(left=58 / width, right=1 - 10 / width, bottom=40 / height,
                               top=1 - 8 / height, wspace=75 / (0.5 * width))

    def resizeEvent(self, event):
        self._place_axes_margins(self.figure, event.size().width(), event.size().height())
        super().resizeEvent(event)

    def refresh(self, history) -> None:
        """Redraw from an ``EnergyHistory`` if it changed since the last call."""
        stamp = history.latest()["time"] if len(history) else None
        if stamp == self._shown and len(history) > 1:
            return
        self._shown = stamp
        data = history.arrays()
        if len(data["time"]) > MAX_POINTS:  # more points than pixels only costs draw time
            keep = np.linspace(0, len(data["time"]) - 1, MAX_POINTS).astype(int)
            data = {k: v[keep] for k, v in data.items()}
        t = data["time"]
        for name, _color, _width in CURVES:
            self.lines[name].set_data(t, data[name] / 1e3)
        drift = data["total"] - data["total"][0] if len(t) else t
        self.drift_line.set_data(t, drift)
        for axes in (self.energy_axes, self.drift_axes):
            axes.relim()
            axes.autoscale_view()
            if len(t) > 1:
                axes.set_xlim(t[0], max(t[-1], t[0] + 1e-3))
        low, high = self.energy_axes.get_ylim()
        self.energy_axes.set_ylim(low, high + 0.3 * (high - low))  # headroom for the legend
        self.draw_idle()
