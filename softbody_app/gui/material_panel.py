"""Material panel: spring K and damper D (for all types and per type), mass, contact.

Every value applies live to the running body (the session keeps the state); the sliders
under "K, all types" and "D, all types" sweep K and D on a log scale while the body runs,
so that a change can be felt.
"""
from __future__ import annotations

import math

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import QFormLayout, QGridLayout, QGroupBox, QLabel, QSlider, QWidget

from ..core.lattice import SPRING_TYPES
from .fields import number_field, set_quietly

K_RANGE = (0.0, 1e7)        # N/m (the core: any K >= 0; the box widens to show more)
D_RANGE = (0.0, 1e5)        # N s/m
#: the sliders' log-scale spans (the boxes take any value >= 0)
K_SLIDER = (10.0, 1e5)      # N/m
D_SLIDER = (0.1, 1e3)       # N s/m
SLIDER_STEPS_PER_DECADE = 50


class LogSlider(QSlider):
    """A horizontal slider over [low, high] on a log scale; ``moved_to`` gives the value."""

    moved_to = Signal(float)

    def __init__(self, low: float, high: float, tip: str = ""):
        super().__init__(Qt.Horizontal)
        self.low, self.high = low, high
        self.setRange(0, int(round(SLIDER_STEPS_PER_DECADE * math.log10(high / low))))
        self.setToolTip(tip)
        self.valueChanged.connect(lambda position: self.moved_to.emit(self.value_at(position)))

    def value_at(self, position: int) -> float:
        value = self.low * 10.0 ** (position / SLIDER_STEPS_PER_DECADE)
        return float(f"{value:.3g}")  # round numbers in the boxes and the scene file

    def show_value(self, value: float) -> None:
        """Put the handle at ``value`` (clamped to the span) without emitting."""
        value = min(max(float(value), self.low), self.high)
        self.blockSignals(True)
        self.setValue(int(round(SLIDER_STEPS_PER_DECADE * math.log10(value / self.low))))
        self.blockSignals(False)


class MaterialPanel(QGroupBox):
    edited = Signal(dict)   # dotted scene values; the session applies them live (state kept)

    def __init__(self, scene, parent=None):
        super().__init__("Material", parent)
        form = QFormLayout(self)
        springs = scene.springs
        self.k_all = number_field(springs.structural.stiffness, *K_RANGE, unit="N/m", decimals=0,
                                  step=100, tip="Spring coefficient K of every spring type")
        self.d_all = number_field(springs.structural.damping, *D_RANGE, unit="N s/m", decimals=1,
                                  step=5, tip="Damper coefficient D of every spring type")
        self.k_all.valueChanged.connect(lambda v: self.edited.emit(_all("stiffness", v)))
        self.d_all.valueChanged.connect(lambda v: self.edited.emit(_all("damping", v)))
        self.k_slider = LogSlider(*K_SLIDER, tip="Sweep K of every spring type, live (log scale)")
        self.d_slider = LogSlider(*D_SLIDER, tip="Sweep D of every spring type, live (log scale)")
        self.k_slider.moved_to.connect(lambda v: self._slid(self.k_all, "stiffness", v))
        self.d_slider.moved_to.connect(lambda v: self._slid(self.d_all, "damping", v))
        form.addRow("K, all types", self.k_all)
        form.addRow("", self.k_slider)
        form.addRow("D, all types", self.d_all)
        form.addRow("", self.d_slider)

        grid_box = QWidget()
        grid = QGridLayout(grid_box)
        grid.setContentsMargins(0, 0, 0, 0)
        grid.addWidget(QLabel("type"), 0, 0)
        grid.addWidget(QLabel("K"), 0, 1)
        grid.addWidget(QLabel("D"), 0, 2)
        self.k, self.d = {}, {}
        for row, kind in enumerate(SPRING_TYPES, start=1):
            grid.addWidget(QLabel(kind), row, 0)
            k = number_field(0.0, *K_RANGE, unit="N/m", decimals=0, step=100,
                             tip=f"Spring coefficient of the {kind} springs (0 and D = 0: none)")
            d = number_field(0.0, *D_RANGE, unit="N s/m", decimals=1, step=5,
                             tip=f"Damper coefficient of the {kind} springs")
            k.valueChanged.connect(lambda v, t=kind: self.edited.emit({f"springs.{t}.stiffness": v}))
            d.valueChanged.connect(lambda v, t=kind: self.edited.emit({f"springs.{t}.damping": v}))
            grid.addWidget(k, row, 1)
            grid.addWidget(d, row, 2)
            self.k[kind], self.d[kind] = k, d
        form.addRow(grid_box)

        self.mass = number_field(scene.body.particle_mass, 0.001, 100.0, unit="kg", decimals=3, step=0.1,
                                 tip="Mass of each particle")
        self.mass.valueChanged.connect(lambda v: self.edited.emit({"body.mass": float(v)}))
        form.addRow("Particle mass", self.mass)
        self.restitution = number_field(scene.contact.restitution, 0.0, 1.0, decimals=2, step=0.05,
                                        tip="Normal coefficient of restitution e")
        self.restitution.valueChanged.connect(
            lambda v: self.edited.emit({"contact.restitution": float(v)}))
        form.addRow("Restitution", self.restitution)
        self.friction = number_field(scene.contact.friction, 0.0, 2.0, decimals=2, step=0.05,
                                     tip="Coulomb friction coefficient mu")
        self.friction.valueChanged.connect(lambda v: self.edited.emit({"contact.friction": float(v)}))
        form.addRow("Friction μ", self.friction)
        self.refresh(scene)

    def _slid(self, box, field: str, value: float) -> None:
        set_quietly(box, value)
        self.edited.emit(_all(field, value))

    def refresh(self, scene) -> None:
        for kind in SPRING_TYPES:
            params = getattr(scene.springs, kind)
            set_quietly(self.k[kind], params.stiffness)
            set_quietly(self.d[kind], params.damping)
        set_quietly(self.k_all, scene.springs.structural.stiffness)
        set_quietly(self.d_all, scene.springs.structural.damping)
        if not self.k_slider.isSliderDown():  # the handle stays under the user's pointer
            self.k_slider.show_value(max(scene.springs.structural.stiffness, K_SLIDER[0]))
        if not self.d_slider.isSliderDown():
            self.d_slider.show_value(max(scene.springs.structural.damping, D_SLIDER[0]))
        set_quietly(self.mass, scene.body.particle_mass)
        set_quietly(self.restitution, scene.contact.restitution)
        set_quietly(self.friction, scene.contact.friction)


def _all(field: str, value: float) -> dict:
    return {f"springs.{kind}.{field}": float(value) for kind in SPRING_TYPES}
