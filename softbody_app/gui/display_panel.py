"""Display panel: what the 3D view draws (surface, springs, particles, colour)."""
from __future__ import annotations

from PySide6.QtCore import Signal
from PySide6.QtWidgets import QCheckBox, QComboBox, QFormLayout, QGroupBox, QPushButton

from ..core.lattice import SPRING_TYPES

COLOR_CHOICES = (("none", "plain"), ("strain", "spring strain"), ("speed", "particle speed"))


class DisplayPanel(QGroupBox):
    changed = Signal()        # read ``options()`` for the new DisplayOptions
    reset_camera = Signal()

    def __init__(self, parent=None):
        super().__init__("Display", parent)
        form = QFormLayout(self)
        self.surface = QCheckBox("cube surface")
        self.surface.setChecked(True)
        form.addRow(self.surface)
        self.springs = {}
        for kind in SPRING_TYPES:
            box = QCheckBox(f"{kind} springs")
            self.springs[kind] = box
            form.addRow(box)
        self.particles = QCheckBox("particles")
        form.addRow(self.particles)
        self.color = QComboBox()
        for name, label in COLOR_CHOICES:
            self.color.addItem(label, name)
        self.color.setToolTip("Colour the body by spring strain (|l - r| / r) or particle speed (m/s)")
        form.addRow("Colour by", self.color)
        self.text = QCheckBox("overlay text in the view")
        self.text.setChecked(True)
        form.addRow(self.text)
        camera = QPushButton("Reset camera")
        camera.clicked.connect(self.reset_camera)
        form.addRow(camera)
        for box in (self.surface, self.particles, self.text, *self.springs.values()):
            box.toggled.connect(lambda _on: self.changed.emit())
        self.color.currentIndexChanged.connect(lambda _i: self.changed.emit())

    def values(self) -> dict:
        """Keyword arguments of ``render.view.DisplayOptions``."""
        return dict(surface=self.surface.isChecked(),
                    springs=frozenset(k for k, box in self.springs.items() if box.isChecked()),
                    particles=self.particles.isChecked(), color=self.color.currentData(),
                    show_text=self.text.isChecked())
