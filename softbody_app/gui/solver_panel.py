"""Solver panel: integrator, time step with the core's stable limit, steps per frame, and the
adaptive integrators' tolerances."""
from __future__ import annotations

import math

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (QCheckBox, QComboBox, QFormLayout, QGroupBox, QHBoxLayout, QLabel,
                               QLineEdit, QPushButton, QWidget)

from ..core import INTEGRATOR_NAMES
from ..core.scene import ADAPTIVE_INTEGRATORS, COARSE_LEVELS, COARSE_MIN_EDGE, COARSE_STIFFNESS_RATIO
from .fields import integer_field, number_field, set_quietly
from .session import DISPLAY_STEP

INTEGRATOR_LABELS = {"explicit-euler": "Explicit Euler", "midpoint": "Midpoint (RK2)",
                     "rk4": "Runge-Kutta 4", "implicit-euler": "Implicit Euler (backward)",
                     "dopri5": "Dormand-Prince 5(4), adaptive", "dop853": "DOP853, adaptive"}
COARSE_LEVEL_LABELS = {"auto": "auto (two-level where it pays)", "on": "two-level",
                       "off": "block Jacobi"}


class SolverPanel(QGroupBox):
    edited = Signal(dict)            # dotted solver values (apply live)
    realtime_changed = Signal(bool)
    steps_changed = Signal(int)
    use_suggested = Signal()
    use_display_step = Signal()      # implicit Euler: dt = DISPLAY_STEP, a step per 60 Hz frame

    def __init__(self, scene, parent=None):
        super().__init__("Solver", parent)
        form = QFormLayout(self)
        self.integrator = QComboBox()
        for name in INTEGRATOR_NAMES:
            self.integrator.addItem(INTEGRATOR_LABELS.get(name, name), name)
        self.integrator.setToolTip("Time integrator (applies at once, the run continues)")
        self.integrator.activated.connect(
            lambda _i: self.edited.emit({"solver.integrator": self.integrator.currentData()}))
        form.addRow("Integrator", self.integrator)

        # dt is shown in ms: the interesting range (0.1 to 10 ms) reads without exponents
        self.dt = number_field(scene.solver.dt * 1e3, 0.01, 50.0, unit="ms", decimals=3, step=0.1,
                               tip="Time step (applies at once)")
        self.dt.valueChanged.connect(lambda v: self.edited.emit({"solver.dt": float(v) * 1e-3}))
        form.addRow("Time step dt", self.dt)
        limit_row = QWidget()
        row = QHBoxLayout(limit_row)
        row.setContentsMargins(0, 0, 0, 0)
        self.limit = QLabel("")
        self.limit.setToolTip("Linear stability limit of this integrator on this model, from the "
                              "fastest mode of the rest-pose linearisation (core.stability)")
        self.use = QPushButton("Use")
        self.use.setToolTip("Set dt to the suggested stable step (0.8 x the limit)")
        self.use.clicked.connect(self._use_clicked)
        self._implicit = False
        row.addWidget(self.limit, 1)
        row.addWidget(self.use)
        form.addRow("Stable dt", limit_row)

        self.realtime = QCheckBox("real time (steps chosen per frame)")
        self.realtime.setChecked(True)
        self.realtime.setToolTip("Take as many steps per frame as keep simulated time equal to wall "
                                 "time, within a compute budget per frame")
        self.realtime.toggled.connect(self._realtime)
        form.addRow("Pacing", self.realtime)
        self.steps = integer_field(8, 1, 1000, unit="steps", tip="Steps per displayed frame")
        self.steps.valueChanged.connect(lambda v: self.steps_changed.emit(int(v)))
        self.steps.setEnabled(False)
        form.addRow("Steps / frame", self.steps)

        self.newton = number_field(scene.solver.newton_tolerance, 1e-6, 1.0, unit="m/s", decimals=6,
                                   step=1e-4, tip="Implicit Euler: Newton stops when the largest "
                                                  "velocity update is below this")
        self.newton.valueChanged.connect(
            lambda v: self.edited.emit({"solver.newton_tolerance": float(v)}))
        form.addRow("Newton tolerance", self.newton)
        self.linearized = QCheckBox("one Newton iteration (Baraff && Witkin)")
        self.linearized.toggled.connect(lambda on: self.edited.emit({"solver.linearized": bool(on)}))
        form.addRow("Implicit", self.linearized)
        self.coarse_level = QComboBox()
        for name in COARSE_LEVELS:
            self.coarse_level.addItem(COARSE_LEVEL_LABELS.get(name, name), name)
        self.coarse_level.setToolTip("Implicit Euler: CG's preconditioner. Two-level adds a coarse "
                                     "correction over blocks of the lattice to block Jacobi; auto "
                                     f"uses it where h^2 k/m > {COARSE_STIFFNESS_RATIO:g} on bodies of "
                                     f"n >= {COARSE_MIN_EDGE}")
        self.coarse_level.activated.connect(
            lambda _i: self.edited.emit({"solver.coarse_level": self.coarse_level.currentData()}))
        form.addRow("CG preconditioner", self.coarse_level)

        # tolerances as text: 1e-6 reads as typed, and the core's validator words any mistake
        self.rtol = QLineEdit()
        self.rtol.setToolTip("Adaptive integrators: relative error allowed per step "
                             "(dt is then the first trial step and the upper bound)")
        self.rtol.editingFinished.connect(lambda: self.edited.emit({"solver.rtol": _number(self.rtol.text())}))
        form.addRow("Relative tolerance", self.rtol)
        self.atol = QLineEdit()
        self.atol.setToolTip("Adaptive integrators: absolute error allowed per step, m for positions "
                             "and m/s for velocities: one number, or two as 'x, v' (empty: rtol's value)")
        self.atol.editingFinished.connect(lambda: self.edited.emit({"solver.atol": _atol(self.atol.text())}))
        form.addRow("Absolute tolerance", self.atol)
        self.refresh(scene)

    def _use_clicked(self):
        (self.use_display_step if self._implicit else self.use_suggested).emit()

    def _realtime(self, on: bool):
        self.steps.setEnabled(not on)
        self.realtime_changed.emit(bool(on))

    def refresh(self, scene) -> None:
        solver = scene.solver
        set_quietly(self.integrator, solver.integrator)
        set_quietly(self.dt, solver.dt * 1e3)
        set_quietly(self.newton, solver.newton_tolerance)
        set_quietly(self.linearized, solver.linearized)
        set_quietly(self.coarse_level, solver.coarse_level)
        self.rtol.setText(f"{solver.rtol:g}")
        atol = solver.atol
        self.atol.setText("" if atol is None else ", ".join(f"{a:g}" for a in atol)
                          if isinstance(atol, tuple) else f"{atol:g}")
        adaptive = solver.integrator in ADAPTIVE_INTEGRATORS
        self.rtol.setEnabled(adaptive)
        self.atol.setEnabled(adaptive)
        implicit = solver.integrator == "implicit-euler"
        self.newton.setEnabled(implicit)
        self.linearized.setEnabled(implicit)
        self.coarse_level.setEnabled(implicit)

    def show_limits(self, limit: float, suggested: float, dt: float, implicit: bool = False) -> None:
        """Stable limit and suggestion (s), coloured red when dt is above the limit.  For
        implicit Euler, which has no limit, the button offers DISPLAY_STEP, one step per
        frame of a 60 Hz display: the large step it is there for."""
        self._implicit = implicit
        self.use.setText("Use")
        self.use.setToolTip("Set dt to the suggested stable step (0.8 x the limit)")
        if not math.isfinite(limit):
            self.limit.setText("unconditionally stable (linear)" if implicit else "no springs: no limit")
            self.limit.setStyleSheet("")
            if implicit:
                self.use.setText(f"Use {DISPLAY_STEP * 1e3:.3g} ms")
                self.use.setToolTip("Set dt to one step per displayed frame, the large step implicit "
                                    "Euler is for (the run continues)")
            self.use.setEnabled(implicit and not math.isclose(dt, DISPLAY_STEP, rel_tol=1e-9))
            return
        above = dt > limit
        self.limit.setText(f"≤ {limit * 1e3:.3g} ms · use {suggested * 1e3:.3g} ms")
        self.limit.setStyleSheet("color: #c62828; font-weight: bold" if above else "color: #2e7d32")
        self.use.setEnabled(True)


def _number(text: str):
    """The typed number, or the text itself for the scene's validator to word the mistake."""
    try:
        return float(text)
    except ValueError:
        return text.strip()


def _atol(text: str):
    """'' (rtol's value), one number, or 'x, v' as a pair; else the text, for the validator."""
    parts = [p for p in text.replace(";", ",").split(",") if p.strip()]
    if not parts:
        return None
    values = [_number(p) for p in parts]
    return values[0] if len(values) == 1 else values
