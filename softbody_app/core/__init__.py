"""The physics core: numpy, scipy and numba-compiled kernels only (no rendering, no Qt).

Typical use::

    from softbody_app.core import load_preset, Simulation
    sim = Simulation.from_scene(load_preset("plane"))
    sim.advance(2.0)
    print(sim.energies())
"""
from .colliders import TERRAINS, Bowl, Plane, Sphere
from .energy import energies
from .errors import SceneError, SimulationDiverged
from .lattice import SPRING_TYPES
from .model import Model, State, build_model
from .scene import (INTEGRATOR_NAMES, TERRAIN_NAMES, Scene, load_preset, load_scene,
                    preset_names, save_scene, scene_from_dict, scene_to_dict, scene_to_toml)
from .simulation import Simulation

__all__ = [
    "TERRAINS", "Bowl", "Plane", "Sphere", "energies", "SceneError", "SimulationDiverged",
    "SPRING_TYPES", "Model", "State", "build_model", "INTEGRATOR_NAMES", "TERRAIN_NAMES",
    "Scene", "load_preset", "load_scene", "preset_names", "save_scene", "scene_from_dict",
    "scene_to_dict", "scene_to_toml", "Simulation",
]
