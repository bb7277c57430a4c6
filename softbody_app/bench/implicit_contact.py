"""Implicit Euler's contact at large steps (issue 20), measured: Coulomb braking, resting
quiet, steps up to seconds, and how far the default Newton tolerance is from backward Euler.

    python -m softbody_app.bench.implicit_contact braking [--n 4] [--stiffness K] [--dt DT ...]
    python -m softbody_app.bench.implicit_contact resting [--stiffness K] [--dt DT ...]
    python -m softbody_app.bench.implicit_contact large-steps [--stiffness K] [--dt DT ...]
    python -m softbody_app.bench.implicit_contact backward-euler [--n 10] [--duration T] [--dt DT ...]

Each prints one line per dt; docs/implicit-contact.md quotes them.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from ..core import Simulation, SimulationDiverged, build_model, load_preset

G = 9.8
SPRING_KINDS = ("structural", "shear", "bending")


def _stiffness(k):
    return {f"springs.{kind}.stiffness": k for kind in SPRING_KINDS}


def _implicit(preset, dt, values):
    return Simulation.from_scene(load_preset(preset).with_values({
        "solver.integrator": "implicit-euler", "solver.dt": dt, **values}))


def _work(sim) -> str:
    s = sim.stats
    steps = max(sim.steps, 1)
    return (f"Newton/step {s['newton_iterations'] / steps:.2f}, CG/step {s['cg_iterations'] / steps:.1f}, "
            f"split steps {s.get('split_steps', 0)} ({s.get('substeps', 0)} substeps)")


def braking(n, stiffness, dt, mu=0.3, speed=3.0, duration=0.8) -> str:
    """A flat cube resting on the plane, sliding at ``speed`` m/s: the fitted deceleration
    (m/s^2) while it still slides, against mu g."""
    sim = _implicit("plane", dt, {"body.n": n, "body.rotation": 0.0, "body.center": [0.0, 1.0, 0.0],
                                  "body.velocity": [speed, 0.0, 0.0], "contact.friction": mu,
                                  **_stiffness(stiffness)})
    times, speeds = [], []
    while sim.time < duration - 1e-9:
        sim.step()
        times.append(sim.time)
        speeds.append(sim.state.v[:, 0].mean())
    times, speeds = np.array(times), np.array(speeds)
    sliding = (times > 0.1) & (speeds > 0.3)
    rate = -np.polyfit(times[sliding], speeds[sliding], 1)[0] if sliding.sum() > 2 else float("nan")
    return (f"braking n={n} K={stiffness:g} dt={dt:.4g}: {rate:.3f} m/s^2 = {rate / (mu * G):.4f} mu g; "
            f"{_work(sim)}")


def resting(stiffness, dt, duration=9.0) -> str:
    """The plane preset: kinetic energy (J) after ``duration`` s."""
    sim = _implicit("plane", dt, _stiffness(stiffness))
    sim.advance(duration)
    return (f"resting K={stiffness:g} dt={dt:g}: kinetic energy at {sim.time:.1f} s "
            f"{sim.energies()['kinetic']:.3e} J; {_work(sim)}")


def large_steps(stiffness, dt, duration=5.0) -> str:
    """The plane preset for ``duration`` s: the largest total energy against the start's,
    the kinetic energy at the end and the lowest particle's height above the plane."""
    sim = _implicit("plane", dt, _stiffness(stiffness))
    start = top = sim.energies()["total"]
    failed = ""
    try:
        for _ in range(int(round(duration / dt))):
            sim.step()
            top = max(top, sim.energies()["total"])
    except SimulationDiverged as exc:
        failed = f"; raised: {exc}"
    e = sim.energies()
    return (f"large steps K={stiffness:g} dt={dt:g}: {sim.steps} steps to t = {sim.time:.2f} s, "
            f"energy start {start:.4g} J, highest {top:.4g} J (above start: {top > start}), "
            f"kinetic at the end {e['kinetic']:.3g} J, lowest particle {sim.state.x[:, 1].min() + 1.0:+.2e} m "
            f"from the plane; {_work(sim)}{failed}")


def backward_euler(n, dt, duration=0.5, reference_dt=2.5e-5, reference=None) -> str:
    """The spinning free cube: rms distance (m) of the default run from a tightly solved
    backward Euler run (1e-10 m/s, CG 1e-10), over backward Euler's own error against RK4
    at ``reference_dt``."""
    model = build_model(load_preset("free").with_values({"body.n": n}))
    if reference is None:
        reference = Simulation(model, "rk4", reference_dt)
        reference.advance(duration)
    tight = Simulation(model, "implicit-euler", dt, newton_tolerance=1e-10, cg_tolerance=1e-10)
    tight.advance(duration)
    default = Simulation(model, "implicit-euler", dt)
    start = time.perf_counter()
    default.advance(duration)
    wall = time.perf_counter() - start

    def rms(a, b):
        return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))

    error = rms(tight.state.x, reference.state.x)
    distance = rms(default.state.x, tight.state.x)
    return (f"backward Euler n={n} dt={dt:g}: its error {error:.3e} m, default run from it {distance:.3e} m, "
            f"ratio {distance / error:.5f}; default {_work(default)}, {wall:.1f} s")


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m softbody_app.bench.implicit_contact",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("case", choices=("braking", "resting", "large-steps", "backward-euler"))
    parser.add_argument("--dt", type=float, nargs="+", default=None, help="steps, s")
    parser.add_argument("--stiffness", type=float, nargs="+", default=[2000.0, 1e5], help="N/m")
    parser.add_argument("--n", type=int, default=None, help="particles per edge")
    parser.add_argument("--duration", type=float, default=None, help="s")
    args = parser.parse_args(argv)
    if args.case == "backward-euler":
        n = args.n or 10
        duration = args.duration or 0.5
        dts = args.dt or [1e-4, 2.5e-4, 1e-3, 4e-3, 1 / 60, 0.05]
        model = build_model(load_preset("free").with_values({"body.n": n}))
        reference = Simulation(model, "rk4", 2.5e-5)
        reference.advance(duration)
        for dt in dts:
            print(backward_euler(n, dt, duration, reference=reference), flush=True)
        return 0
    defaults = {"braking": [1 / 60, 0.05, 0.06, 0.1], "resting": [0.06, 0.1],
                "large-steps": [0.1, 0.25, 0.5, 1.0]}
    for k in args.stiffness:
        for dt in args.dt or defaults[args.case]:
            if args.case == "braking":
                line = braking(args.n or 4, k, dt)
            elif args.case == "resting":
                line = resting(k, dt, args.duration or 9.0)
            else:
                line = large_steps(k, dt, args.duration or 5.0)
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
