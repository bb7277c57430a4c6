"""Scene panel: preset, terrain, scene files, and the selected body's particles per edge
and placement (the material panel's body list or a click in the view selects the body)."""
from __future__ import annotations

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (QComboBox, QFormLayout, QGroupBox, QHBoxLayout, QPushButton,
                               QWidget)

from ..core import load_preset, preset_names, scene_to_dict
from .body_selection import particles_per_edge, scene_bodies
from .fields import integer_field, number_field, set_quietly

#: terrain choices as (name, label); a terrain's colliders are those of the preset of that
#: name (the sphere preset puts a floor under the ball), "custom" marks anything else
TERRAIN_CHOICES = (("plane", "Plane"), ("tilted-plane", "Tilted plane"),
                   ("sphere", "Sphere (on a floor)"), ("bowl", "Bowl"), ("none", "None (free fall)"),
                   ("custom", "Custom (from the scene file)"))


N_MAX = 2 ** 31 - 1  # QSpinBox's largest: the core's own bound on n is only n >= 2


class ScenePanel(QGroupBox):
    edited = Signal(dict)          # dotted scene values that need a new model
    body_edited = Signal(dict)     # values relative to the selected body (``Session.change_body``)
    refine_requested = Signal(int)  # particles per edge of the selected body
    preset_chosen = Signal(str)
    load_requested = Signal()
    save_requested = Signal()

    def __init__(self, scene, parent=None):
        super().__init__("Scene", parent)
        form = QFormLayout(self)
        self.preset = QComboBox()
        self.preset.addItem("(modified)", "")
        self._presets = {name: load_preset(name) for name in preset_names()}
        for name in self._presets:
            self.preset.addItem(name, name)
        self.preset.setToolTip("Load a preset scene (resets the run)")
        self.preset.activated.connect(self._preset)
        form.addRow("Preset", self.preset)

        self.terrain = QComboBox()
        for name, label in TERRAIN_CHOICES:
            self.terrain.addItem(label, name)
        self.terrain.setToolTip("The static collider (a new model: resets the run)")
        self.terrain.activated.connect(self._terrain)
        form.addRow("Terrain", self.terrain)

        files = QWidget()
        row = QHBoxLayout(files)
        row.setContentsMargins(0, 0, 0, 0)
        load, save = QPushButton("Load…"), QPushButton("Save…")
        load.setToolTip("Open a scene TOML file")
        save.setToolTip("Save the current settings as a scene TOML file")
        load.clicked.connect(self.load_requested)
        save.clicked.connect(self.save_requested)
        row.addWidget(load)
        row.addWidget(save)
        form.addRow("Scene file", files)

        body = scene.body
        # the core takes any n >= 2 (n^3 particles: n = 30 is 27 000, about 0.3 s a step)
        self.n = integer_field(body.n, 2, N_MAX, tip="Particles per edge of the selected body (a "
                                                     "cube: n^3 particles; a ball or mesh: along its "
                                                     "longest axis, a finer lattice of the same jelly)")
        self.n.valueChanged.connect(lambda v: self.refine_requested.emit(int(v)))
        form.addRow("Particles / edge", self.n)
        edge = body.size if not isinstance(body.size, tuple) else max(body.size)  # a box: [Lx, Ly, Lz]
        self.size = number_field(edge, 0.5, 10.0, unit="m", decimals=2, step=0.25,
                                 tip="Edge length of the selected cube")
        self.size.valueChanged.connect(lambda v: self.body_edited.emit({"size": float(v)}))
        form.addRow("Edge length", self.size)
        self.height = number_field(body.center[1], -5.0, 40.0, unit="m", decimals=2, step=0.5,
                                   tip="Height y of the selected body's centre at t = 0")
        self.height.valueChanged.connect(self._height)
        form.addRow("Height", self.height)
        self.rotation = number_field(body.rotation, -180.0, 180.0, unit="°", decimals=1, step=5.0,
                                     tip="Initial rotation about the rotation axis")
        self.rotation.valueChanged.connect(lambda v: self.body_edited.emit({"rotation": float(v)}))
        form.addRow("Rotation", self.rotation)
        self._scene = scene
        self.selected = 0
        self.refresh(scene)

    def terrain_colliders(self, name: str) -> list:
        """Collider tables of a terrain choice (the preset's, or [] for none)."""
        if name == "none":
            return []
        preset = self._presets.get(name)
        if preset is None:
            return [{"type": name}]
        return scene_to_dict(preset)["colliders"]

    def terrain_name(self, scene) -> str:
        colliders = scene_to_dict(scene)["colliders"]
        for name, _label in TERRAIN_CHOICES:
            if name != "custom" and colliders == self.terrain_colliders(name):
                return name
        return "custom"

    def _terrain(self, _index):
        name = self.terrain.currentData()
        if name == "custom":  # not a choice, only shown for scenes loaded from a file
            set_quietly(self.terrain, self.terrain_name(self._scene))
            return
        self.edited.emit({"colliders": self.terrain_colliders(name)})

    def _preset(self, _index):
        name = self.preset.currentData()
        if name:
            self.preset_chosen.emit(name)

    def _height(self, value):
        cx, _cy, cz = scene_bodies(self._scene)[self.selected].center
        self.body_edited.emit({"center": [cx, float(value), cz]})

    def refresh(self, scene, selected: int = 0, info=None) -> None:
        """Show ``scene``; the body fields are body ``selected``'s (``info``: its ``BodyInfo``
        in the running model, for the particles along a ball's or mesh's longest axis)."""
        self._scene = scene
        bodies = scene_bodies(scene)
        self.selected = selected if 0 <= selected < len(bodies) else 0
        body = bodies[self.selected]
        cube = getattr(body, "shape", "cube") == "cube"
        # name the preset while the settings are exactly a preset's, else "(modified)"
        match = next((name for name, preset in self._presets.items() if preset == scene), "")
        set_quietly(self.preset, match)
        set_quietly(self.terrain, self.terrain_name(scene))
        set_quietly(self.n, max(particles_per_edge(body, info), 2))
        # the edge length is a cube's; other shapes have their own sizes (radius, dims, scale)
        self.size.setEnabled(cube)
        if cube:
            set_quietly(self.size, body.size)
        set_quietly(self.height, body.center[1])
        set_quietly(self.rotation, body.rotation)

