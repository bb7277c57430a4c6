"""Contact on the drawn surface: resting and rolling sphere bodies, with and without it.

Checks independent of the solver: the drawn vertices W x (each body's embedding) against the
plane's signed distance, and the mass centre's height.  ``without`` runs the same integrator
with contact on the lattice particles only (its ``surface`` contact removed), for comparison.

``python -m softbody_app.bench.surface_contact_runs`` prints, per integrator at its default dt: the deepest drawn vertex of a resting jelly ball (r = 2 m, default spacing r / 4.5)
over 2 s, and for a ball first settled for 3 s, then set rolling at 2 m/s, the spread of its
centre's height between 2 and 4 s of rolling; and how the gummy-star preset settles under
implicit Euler (docs/contact.md, "Contact on the drawn surface").
"""
from __future__ import annotations

import sys

import numpy as np

from ..core import Simulation, build_model, scene_from_dict
from ..core.model import State

#: every integrator at its default dt (s)
DEFAULT_DT = (("explicit-euler", 1e-3), ("midpoint", 1e-3), ("rk4", 2e-3), ("implicit-euler", 1 / 60))
#: the reference jelly ball's material; FIRM is 30x stiffer (rk4 needs a shorter dt for it)
JELLY = {"density": 15.625, "youngs_modulus": 32906.25, "damping_ratio": 0.54}
FIRM = {"density": 15.625, "youngs_modulus": 1e6, "damping_ratio": 0.54}


def ball_scene(material, integrator, dt, friction=0.5):
    """A sphere body of radius 2 m just touching the plane y = -1."""
    return scene_from_dict({
        "bodies": [dict(shape="sphere", radius=2.0, center=[0.0, 1.0, 0.0], **material)],
        "colliders": [{"type": "plane"}], "contact": {"friction": friction},
        "solver": {"integrator": integrator, "dt": dt, "duration": 1.0}})


def simulation(material, integrator, dt, surface=True):
    model = build_model(ball_scene(material, integrator, dt))
    sim = Simulation(model, integrator, dt)
    if not surface:
        sim.integrator.surface = None
    return model, sim


def deepest_drawn(model, x) -> float:
    """Deepest drawn vertex below the plane (m, 0 if none)."""
    points = model.bodies[0].embedding.positions(x)
    return max(0.0, float(-model.colliders[0].signed_distance(points).min()))


def centre(model, x) -> np.ndarray:
    return (model.mass[:, None] * x).sum(axis=0) / model.mass.sum()


def resting(material, integrator, dt, surface=True, duration=2.0, every=0.05) -> float:
    model, sim = simulation(material, integrator, dt, surface)
    deepest = 0.0
    steps = max(1, int(round(every / dt)))
    for _ in range(int(round(duration / (steps * dt)))):
        sim.step(steps)
        deepest = max(deepest, deepest_drawn(model, sim.state.x))
    return deepest


def rolling(material, integrator, dt, surface=True, speed=2.0, settle=3.0, duration=4.0, every=0.02):
    """(rest height m, spread of the centre's height over the second half of the roll m,
    distance rolled m, deepest drawn vertex m): settled at rest, then given the velocity field
    of rolling without slip, v = V + omega x (x - c), omega = V / (centre height)."""
    model, sim = simulation(material, integrator, dt, surface)
    sim.advance(settle)
    x = sim.state.x.copy()
    c = centre(model, x)
    height = float(model.colliders[0].signed_distance(c[None])[0])
    omega = np.array([0.0, 0.0, -speed / height])
    sim.reset(State(x, np.array([speed, 0.0, 0.0]) + np.cross(omega, x - c), sim.state.t))
    heights, deepest = [], 0.0
    steps = max(1, int(round(every / dt)))  # whole steps per sample, so the run is `duration`
    for _ in range(int(round(duration / (steps * dt)))):
        sim.step(steps)
        heights.append(float(model.colliders[0].signed_distance(centre(model, sim.state.x)[None])[0]))
        deepest = max(deepest, deepest_drawn(model, sim.state.x))
    late = np.asarray(heights[len(heights) // 2:])
    return height, float(np.ptp(late)), float(centre(model, sim.state.x)[0] - c[0]), deepest


def star_settling(surface=True, duration=10.0):
    """Kinetic energy (J) of the gummy-star preset (implicit Euler at 1/60 s) at every 2 s and
    its deepest drawn vertex below the plane (m) over the run."""
    from .. import meshes  # noqa: F401  (installs the mesh reader)
    from ..core import load_preset

    model = build_model(load_preset("gummy-star"))
    sim = Simulation(model, "implicit-euler", 1 / 60)
    if not surface:
        sim.integrator.surface = None
    energies, deepest = [], 0.0
    for _ in range(int(round(duration / 0.5))):
        sim.step(30)
        deepest = max(deepest, deepest_drawn(model, sim.state.x))
        if abs(sim.state.t / 2.0 - round(sim.state.t / 2.0)) < 1e-6:
            energies.append(sim.energies()["kinetic"])
    return energies, deepest


def main(argv=None) -> int:
    print("resting jelly ball, deepest drawn vertex below the plane over 2 s (m):")
    for name, dt in DEFAULT_DT:
        print(f"  {name:15s} dt {dt * 1e3:.3g} ms   surface {resting(JELLY, name, dt):.4f}   "
              f"particles only {resting(JELLY, name, dt, surface=False):.4f}")
    print("rolling at 2 m/s, centre height spread over 2-4 s of rolling (radius 2 m):")
    runs = [(label, material, name, dt) for name, dt in DEFAULT_DT for label, material in (("jelly", JELLY),)]
    runs += [("firm", FIRM, "rk4", 5e-4), ("firm", FIRM, "implicit-euler", 1 / 60)]
    for label, material, name, dt in runs:
        for surface in (True, False):
            height, spread, rolled, deepest = rolling(material, name, dt, surface)
            print(f"  {label:5s} {name:15s} dt {dt * 1e3:.3g} ms {'surface' if surface else 'particles':9s} "
                  f"rest height {height:.4f} m, spread {spread:.4f} m ({100 * spread / 2.0:.2f} % of r), "
                  f"rolled {rolled:.2f} m, deepest drawn vertex {deepest:.4f} m", flush=True)
    print("gummy-star preset, implicit Euler at 1/60 s: kinetic energy at 2, 4, ... 10 s (J):")
    for surface in (True, False):
        energies, deepest = star_settling(surface)
        print(f"  {'surface' if surface else 'particles':9s} " + " ".join(f"{e:.2g}" for e in energies)
              + f"   deepest drawn vertex {deepest:.4f} m", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
