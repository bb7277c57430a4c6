"""Implicit Euler with body-on-body contact (issue 22), measured against one cube.

    python -m softbody_app.bench.implicit_bodies [--n 10] [--dt 0.0166667] [--duration 3]

Prints, per case, ms per step, Newton and CG iterations per step and the body-contact
counters, then the two-cube scene's ratios to each one-cube case:

* one cube dropped: the upper cube alone, falling onto the plane from the same height;
* one cube resting: the lower cube alone on the plane;
* two cubes: the upper cube dropped onto the lower one resting on the plane.

docs/implicit-body-contact.md quotes its output.
"""
from __future__ import annotations

import argparse
import time

from ..core import Simulation, build_model, scene_from_dict

LOWER = (0.0, 1.0, 0.0)    # m: its bottom face 2 m below, on the plane (y = -1)
UPPER = (0.5, 6.0, 0.3)    # m: 1 m above the lower cube, a little off its axis


def scene(n, centers, dt):
    """Cubes of n^3 particles (edge 4 m, the reference jelly) at ``centers`` on the plane."""
    return scene_from_dict({
        "bodies": [{"shape": "cube", "n": n, "size": 4.0, "center": list(c)} for c in centers],
        "colliders": [{"type": "plane"}],
        "solver": {"integrator": "implicit-euler", "dt": dt},
    })


def run(n, centers, dt, duration):
    """(ms per step, Newton per step, CG per step, body-contact counters) after a warm-up step."""
    sim = Simulation(build_model(scene(n, centers, dt)), "implicit-euler", dt)
    sim.step()  # numba's compilation and the caches
    integrator = sim.integrator
    before = dict(integrator.counters)
    steps = max(1, round(duration / dt))
    start = time.perf_counter()
    for _ in range(steps):
        sim.step()
    elapsed = time.perf_counter() - start
    done = {k: integrator.counters[k] - before[k] for k in before}
    bodies = getattr(integrator, "_bodies", None)
    return (1e3 * elapsed / steps, done["newton_iterations"] / steps, done["cg_iterations"] / steps,
            dict(bodies.counters) if bodies is not None else {})


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m softbody_app.bench.implicit_bodies",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=10, help="particles per cube edge")
    parser.add_argument("--dt", type=float, default=1 / 60, help="time step, s")
    parser.add_argument("--duration", type=float, default=3.0, help="simulated time, s")
    args = parser.parse_args(argv)
    cases = {"one cube dropped": [UPPER], "one cube resting": [LOWER], "two cubes": [LOWER, UPPER]}
    results = {}
    for name, centers in cases.items():
        results[name] = run(args.n, centers, args.dt, args.duration)
        ms, newton, cg, counters = results[name]
        extra = f", {counters}" if counters else ""
        print(f"{name} (n = {args.n}, dt = {args.dt:g} s, {args.duration:g} s): {ms:.1f} ms/step, "
              f"Newton/step {newton:.2f}, CG/step {cg:.1f}{extra}", flush=True)
    two = results["two cubes"]
    for name in ("one cube dropped", "one cube resting"):
        one = results[name]
        print(f"two cubes / {name}: {two[0] / one[0]:.2f}x ms, {two[1] / max(one[1], 1e-12):.2f}x Newton, "
              f"{two[2] / max(one[2], 1e-12):.2f}x CG")


if __name__ == "__main__":
    main()
