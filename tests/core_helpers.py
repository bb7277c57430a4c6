"""Shared builders for the physics-core tests (imported by tests/test_*.py of the core).

Plain functions rather than conftest fixtures so that each test reads as physics:
``two_particle_model`` is a single damped spring, ``resting_cube_scene`` a small cube
just above the reference plane.  Units: m, kg, s, N.
"""
from __future__ import annotations

import numpy as np

from softbody_app.core import Scene, Simulation, load_preset
from softbody_app.core.model import ContactParameters, Model

PLANE_HEIGHT = -1.0   # m, the reference plane passes through (0, -1, 0) with normal +y
EXPLICIT = (("explicit-euler", 0.001), ("midpoint", 0.001), ("rk4", 0.002))  # (name, stable dt s)
#: every integrator with a dt it is stable at: implicit Euler at a display frame, 16x explicit's limit
INTEGRATORS = EXPLICIT + (("implicit-euler", 1 / 60),)


def _frozen(values, dtype=float):
    array = np.ascontiguousarray(values, dtype=dtype)
    array.flags.writeable = False
    return array


def two_particle_model(stiffness: float, damping: float, mass: float, rest_length: float,
                       gravity=(0.0, 0.0, 0.0), colliders=(), contact=None) -> Model:
    """Two particles of ``mass`` kg joined by one spring along x, at rest at its rest length."""
    return Model(
        n=2, size=rest_length,
        rest_positions=_frozen([[0.0, 0.0, 0.0], [rest_length, 0.0, 0.0]]),
        initial_velocities=_frozen(np.zeros((2, 3))),
        mass=_frozen([mass, mass]),
        spring_ends=_frozen([[0, 1]], np.int64),
        rest_length=_frozen([rest_length]),
        spring_stiffness=_frozen([stiffness]),
        spring_damping=_frozen([damping]),
        spring_type=_frozen([0], np.int8),
        gravity=_frozen(gravity),
        colliders=tuple(colliders),
        contact=contact or ContactParameters(),
        surface_quads=_frozen(np.zeros((0, 4)), np.int64),
    )


def cube_scene(n: int = 4, **values) -> Scene:
    """The plane preset with ``n`` particles per edge, unrotated, with dotted-key overrides."""
    base = {"body.n": n, "body.rotation": 0.0}
    base.update(values)
    return load_preset("plane").with_values(base)


def resting_cube_scene(n: int = 4, gap: float = 0.02, **values) -> Scene:
    """A cube whose bottom face starts ``gap`` m above the reference plane, unrotated."""
    size = 4.0
    return cube_scene(n, **{"body.center": [0.0, PLANE_HEIGHT + size / 2 + gap, 0.0], **values})


def center_of_mass(model, x) -> np.ndarray:
    m = model.mass
    return (m[:, None] * x).sum(axis=0) / m.sum()


def angular_momentum(model, x, v) -> np.ndarray:
    """Total angular momentum (kg m^2/s) about the centre of mass."""
    m = model.mass[:, None]
    c = center_of_mass(model, x)
    return np.cross(x - c, m * v).sum(axis=0)


def run_recording(scene, integrator, dt, duration, sample_every=10, watch=None, measure=None):
    """Run a scene with one integrator, recording the deepest penetration and the highest total
    energy seen every ``sample_every`` steps (and calling ``watch(measure(x))`` there);
    returns (sim, start energy, deepest, highest)."""
    sim = Simulation.from_scene(scene)
    sim.set_integrator(integrator)
    sim.dt = dt
    start = sim.energies()["total"]
    deepest, highest = 0.0, start
    steps = int(round(duration / dt))
    while sim.steps < steps:
        sim.step(min(sample_every, steps - sim.steps))
        deepest = max(deepest, sim.max_penetration())
        highest = max(highest, sim.energies()["total"])
        if watch is not None:
            watch(measure(sim.state.x))
    return sim, start, deepest, highest
