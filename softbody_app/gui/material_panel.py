"""Material panel: the selected body's spring K and damper D (for all types and per type)
and mass, or its material (density, Young's modulus, damping ratio); contact.

A scene of several bodies edits one at a time: the body list at the top (or a click on a
body in the view) selects it, and the values below are that body's; the others keep theirs.
K, D and mass apply live to the running body (the session keeps the state); the sliders
under "K, all types" and "D, all types" sweep K and D on a log scale while the body runs,
so that a change can be felt.  A body given by its material builds a new model on a change
(its K, D and masses follow from the material and the lattice spacing).
"""
from __future__ import annotations

import math

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (QComboBox, QFormLayout, QGridLayout, QGroupBox, QLabel, QSlider,
                               QWidget)

from ..core.lattice import SPRING_TYPES
from .body_selection import body_names, material_values, scene_bodies, uses_material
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
    edited = Signal(dict)       # dotted scene values (contact); the session applies them live
    body_edited = Signal(dict)  # values relative to the selected body (``Session.change_body``)
    body_chosen = Signal(int)   # the user picked another body from the list

    def __init__(self, scene, parent=None):
        super().__init__("Material", parent)
        form = QFormLayout(self)
        self.form = form
        self.body = QComboBox()
        self.body.setToolTip("The body whose material this panel edits (or click a body in the view)")
        self.body.activated.connect(lambda index: self.body_chosen.emit(int(index)))
        form.addRow("Body", self.body)
        self.selected = 0
        springs = scene.springs
        self.k_all = number_field(springs.structural.stiffness, *K_RANGE, unit="N/m", decimals=0,
                                  step=100, tip="Spring coefficient K of every spring type")
        self.d_all = number_field(springs.structural.damping, *D_RANGE, unit="N s/m", decimals=1,
                                  step=5, tip="Damper coefficient D of every spring type")
        self.k_all.valueChanged.connect(lambda v: self.body_edited.emit(_all("stiffness", v)))
        self.d_all.valueChanged.connect(lambda v: self.body_edited.emit(_all("damping", v)))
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
            k.valueChanged.connect(lambda v, t=kind: self.body_edited.emit({f"springs.{t}.stiffness": v}))
            d.valueChanged.connect(lambda v, t=kind: self.body_edited.emit({f"springs.{t}.damping": v}))
            grid.addWidget(k, row, 1)
            grid.addWidget(d, row, 2)
            self.k[kind], self.d[kind] = k, d
        form.addRow(grid_box)
        self.spring_rows = (self.k_all, self.k_slider, self.d_all, self.d_slider, grid_box)

        self.mass = number_field(scene.body.particle_mass, 0.001, 100.0, unit="kg", decimals=3, step=0.1,
                                 tip="Mass of each particle")
        self.mass.valueChanged.connect(lambda v: self.body_edited.emit({"mass": float(v)}))
        form.addRow("Particle mass", self.mass)
        # a body of material: these instead of K, D and the particle mass
        self.density = number_field(1000.0, 1e-3, 1e5, unit="kg/m³", decimals=2, step=1.0,
                                    tip="Density of the body's material (particle masses follow "
                                        "from it and the lattice spacing)")
        self.youngs_modulus = number_field(1e4, 1e-3, 1e10, unit="Pa", decimals=0, step=100.0,
                                           tip="Young's modulus of the body's material (spring K "
                                               "follows from it and the lattice spacing)")
        self.damping_ratio = number_field(0.1, 0.0, 10.0, decimals=3, step=0.01,
                                          tip="Damping ratio of the body's dampers (1: critical)")
        for box, key in ((self.density, "density"), (self.youngs_modulus, "youngs_modulus"),
                         (self.damping_ratio, "damping_ratio")):
            box.valueChanged.connect(lambda v, k=key: self.body_edited.emit({k: float(v)}))
        form.addRow("Density", self.density)
        form.addRow("Young's modulus", self.youngs_modulus)
        form.addRow("Damping ratio", self.damping_ratio)
        self.material_rows = (self.density, self.youngs_modulus, self.damping_ratio)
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
        self.body_edited.emit(_all(field, value))

    def _show_row(self, widget, visible: bool) -> None:
        widget.setVisible(visible)
        label = self.form.labelForField(widget)
        if label is not None:
            label.setVisible(visible)

    def refresh(self, scene, selected: int = 0) -> None:
        """Show ``scene``'s values, those of body ``selected`` for the body's own."""
        names = body_names(scene)
        if [self.body.itemText(i) for i in range(self.body.count())] != names:
            self.body.blockSignals(True)
            self.body.clear()
            self.body.addItems(names)
            self.body.blockSignals(False)
        self.selected = selected if 0 <= selected < len(names) else 0
        self.body.blockSignals(True)
        self.body.setCurrentIndex(self.selected)
        self.body.blockSignals(False)
        self._show_row(self.body, len(names) > 1)
        spec = scene_bodies(scene)[self.selected]
        material = uses_material(spec)
        for widget in self.spring_rows + (self.mass,):
            self._show_row(widget, not material)
        for widget in self.material_rows:
            self._show_row(widget, material)
        if material:
            for box, value in zip(self.material_rows, material_values(spec)):
                set_quietly(box, value)
        springs = getattr(spec, "springs", None) or scene.springs
        for kind in SPRING_TYPES:
            params = getattr(springs, kind)
            set_quietly(self.k[kind], params.stiffness)
            set_quietly(self.d[kind], params.damping)
        set_quietly(self.k_all, springs.structural.stiffness)
        set_quietly(self.d_all, springs.structural.damping)
        if not self.k_slider.isSliderDown():  # the handle stays under the user's pointer
            self.k_slider.show_value(max(springs.structural.stiffness, K_SLIDER[0]))
        if not self.d_slider.isSliderDown():
            self.d_slider.show_value(max(springs.structural.damping, D_SLIDER[0]))
        set_quietly(self.mass, spec.particle_mass)
        set_quietly(self.restitution, scene.contact.restitution)
        set_quietly(self.friction, scene.contact.friction)


def _all(field: str, value: float) -> dict:
    return {f"springs.{kind}.{field}": float(value) for kind in SPRING_TYPES}
