"""Cost of the explicit methods' body contact in every stage (``core.body_contact_stages``).

    python -m softbody_app.bench.body_stages [--scene stack-3|two-cubes] [--settle s] [--seconds s]

Each explicit method at its default dt runs the scene ``--settle`` s (untimed), then times
``--seconds`` s from that state twice: with the stage rows, and with them switched off (the
end-of-step impacts alone, as before them).  Prints process CPU ms per step, the stage
solve's rows and mean sweeps, the end-of-step impacts per step and the kinetic energy at the
end of each window, and one body alone on the plane for the ratio.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from softbody_app.core import Simulation, build_model, load_preset, scene_from_dict

EXPLICIT = (("explicit-euler", 0.001), ("midpoint", 0.001), ("rk4", 0.002))
CUBE_MASS_PER_PARTICLE = 1.0  # kg


def _stack(count: int) -> dict:
    """``count`` firm 1 m cubes (n = 4, K = 2e4 N/m) 5 mm apart on the plane, each turned 7
    degrees more than the one below (the issue's stack)."""
    springs = {kind: {"stiffness": 2.0e4, "damping": 60.0}
               for kind in ("structural", "shear", "bending")}
    bodies = [{"shape": "cube", "n": 4, "size": 1.0, "mass": CUBE_MASS_PER_PARTICLE,
               "center": [0.0, -0.495 + 1.005 * k + 0.005, 0.0], "rotation": 7.0 * k,
               "rotation_axis": [0.0, 1.0, 0.0], "springs": springs} for k in range(count)]
    return {"bodies": bodies, "colliders": [{"type": "plane"}],
            "body_contact": {"restitution": 0.0, "friction": 0.3}}


def scene_of(name: str, integrator: str, dt: float, bodies: int | None = None):
    """The scene ``name`` (stack-3, stack-5, two-cubes) for ``integrator`` at ``dt``; with
    ``bodies = 1`` its first body alone."""
    if name == "two-cubes":
        scene = load_preset("two-cubes")
        if bodies == 1:
            scene = dataclasses.replace(scene, bodies=scene.bodies[:1])
        return scene.with_values({"solver.integrator": integrator, "solver.dt": dt})
    data = _stack(int(name.split("-")[1]))
    if bodies == 1:
        data["bodies"] = data["bodies"][:1]
    data["solver"] = {"integrator": integrator, "dt": dt}
    return scene_from_dict(data)


def _window(sim, seconds: float, dt: float):
    """(ms per step, mean rows, mean sweeps, impacts per step, kinetic energy J) over seconds."""
    stages = sim.integrator.body_stages
    body_contact = sim.integrator.body_contact
    steps = max(1, int(round(seconds / dt)))
    rows = sweeps = impacts = 0
    elapsed = 0.0
    for _ in range(steps):
        start = time.process_time()
        sim.step(1)
        elapsed += time.process_time() - start
        if stages is not None:
            rows += stages.rows
            sweeps += stages.sweeps
        if body_contact is not None:
            impacts += body_contact.contacts
    v = sim.state.v
    energy = 0.5 * float(np.sum(sim.model.mass[:, None] * v * v))
    return 1e3 * elapsed / steps, rows / steps, sweeps / steps, impacts / steps, energy


def run(name: str, settle: float, seconds: float) -> list[str]:
    lines = [f"{name}: settle {settle} s, then {seconds} s timed (process CPU)",
             "integrator      one body ms | stages: ms  rows sweeps impacts KE J"
             " | off: ms  impacts KE J | ratio to one body (stages, off)"]
    for integrator, dt in EXPLICIT:
        alone = Simulation(build_model(scene_of(name, integrator, dt, bodies=1)), integrator, dt)
        alone.step(5)
        one_ms = _window(alone, seconds, dt)[0]
        sim = Simulation(build_model(scene_of(name, integrator, dt)), integrator, dt)
        sim.step(int(round(settle / dt)))
        state = sim.state.copy()
        on = _window(sim, seconds, dt)
        sim.state = state
        sim.integrator.body_stages = None
        off = _window(sim, seconds, dt)
        lines.append(f"{integrator:14s} {one_ms:8.3f}    | {on[0]:8.3f} {on[1]:5.0f} {on[2]:6.1f} "
                     f"{on[3]:6.1f} {on[4]:.1e} | {off[0]:7.3f} {off[3]:6.1f} {off[4]:.1e} | "
                     f"{on[0] / one_ms:.2f}, {off[0] / one_ms:.2f}")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m softbody_app.bench.body_stages",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="stack-3", choices=("stack-3", "stack-5", "two-cubes"))
    parser.add_argument("--settle", type=float, default=3.0, help="s run before timing")
    parser.add_argument("--seconds", type=float, default=0.5, help="s timed")
    args = parser.parse_args(argv)
    print("\n".join(run(args.scene, args.settle, args.seconds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
