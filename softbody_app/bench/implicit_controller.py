"""Implicit Euler with a step-size controller, measured against fixed steps on the plane preset.

    python -m softbody_app.bench.implicit_controller [--n 10] [--duration 5] [--tol 1e-2 1e-3 ...]

The controller drives the core's ``ImplicitEuler.step`` with a varying step h.  Backward
Euler's local error in x is (h^2 / 2) x'' + O(h^3); with x'' ~ (v1 - v0) / h from the
same step it is estimated as (h / 2) |v1 - v0| per component, weighted by
atol + rtol |x| (atol = tol x edge length, rtol = tol) in an RMS norm.  A step whose
norm exceeds 1 is rejected; the next step is h (0.9 / norm)^(1/2), its factor kept in
[0.2, 5] and h in [H_MIN, h_max], and clipped to land on the sample times.

The error of a run is the largest, over samples every SAMPLE_EVERY s, of the RMS position
error over the edge length against RK4 at a small dt (the converged solution that every
method approaches, bench/contact_precision.py).  Printed per run: that error, wall s,
steps (rejected), Newton and CG iterations.  docs/implicit-controller.md quotes them.
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from ..core import Simulation, build_model, load_preset
from ..core.implicit_euler import ImplicitEuler
from ..core.model import State
from .reference import position_error

SAMPLE_EVERY = 0.1           #: s between the samples the error is taken at
SAFETY, GROW, SHRINK = 0.9, 5.0, 0.2
H_MIN = 1e-5                  #: s: the controller never goes below this step


def plane_model(n: int):
    return build_model(load_preset("plane").with_values({"body.n": n}))


def sample_times(duration: float) -> np.ndarray:
    return np.arange(1, int(round(duration / SAMPLE_EVERY)) + 1) * SAMPLE_EVERY


def reference_samples(model, duration: float, dt: float) -> list:
    """RK4 at ``dt``: positions at every sample time."""
    sim = Simulation(model, "rk4", dt)
    out = []
    for t in sample_times(duration):
        sim.step(int(round(t / dt)) - sim.steps)
        out.append(sim.state.x.copy())
    return out


def _counters(integrator) -> dict:
    c = integrator.counters
    return {"newton": c["newton_iterations"], "cg": c["cg_iterations"]}


def fixed_run(model, dt: float, duration: float, reference) -> dict:
    """Implicit Euler at a fixed ``dt`` (a whole number of steps per sample)."""
    integrator = ImplicitEuler(model)
    state = model.initial_state()
    per_sample = int(round(SAMPLE_EVERY / dt))
    h = SAMPLE_EVERY / per_sample
    errors, steps = [], 0
    start = time.perf_counter()
    for x_ref in reference:
        for _ in range(per_sample):
            state = integrator.step(state, h)
            steps += 1
        errors.append(position_error(state.x, x_ref, model.size))
    wall = time.perf_counter() - start
    return {"label": f"fixed dt = {h:.4g} s", "error": max(errors), "wall": wall, "steps": steps,
            "rejected": 0, **_counters(integrator)}


def local_error_norm(state: State, new: State, h: float, atol: float, rtol: float,
                     last_acceleration=None) -> float:
    """RMS over components of (h / 2) |v1 - v0| / (atol + rtol |x|); with the previous
    step's mean acceleration (m/s^2) also the velocity half, (h / 2) |a1 - a0| over
    atol (as m/s) + rtol |v|."""
    estimate = 0.5 * h * (new.v - state.v)
    scale = atol + rtol * np.maximum(np.abs(state.x), np.abs(new.x))
    squares = np.mean((estimate / scale) ** 2)
    if last_acceleration is None:
        return float(np.sqrt(squares))
    dv = 0.5 * h * ((new.v - state.v) / h - last_acceleration)
    scale_v = atol + rtol * np.maximum(np.abs(state.v), np.abs(new.v))
    return float(np.sqrt(0.5 * (squares + np.mean((dv / scale_v) ** 2))))


def controlled_run(model, tol: float, duration: float, reference, h_max: float = SAMPLE_EVERY,
                   h0: float = 1 / 60, velocity: bool = False, pi: bool = False) -> dict:
    """Implicit Euler with the controller at tolerance ``tol`` (see the module docstring);
    ``velocity``: the norm includes the velocity estimate; ``pi``: a PI step filter
    (Gustafsson's, exponents 0.7 / 2 and 0.4 / 2 on this norm and the last accepted one)."""
    integrator = ImplicitEuler(model)
    state = model.initial_state()
    atol = tol * model.size
    h = h0
    errors, steps, rejected, smallest = [], 0, 0, math.inf
    last_acceleration, last_norm = None, 1.0
    start = time.perf_counter()
    for t_sample, x_ref in zip(sample_times(duration), reference):
        while t_sample - state.t > 1e-12:
            step = min(h, t_sample - state.t)
            new = integrator.step(state, step)
            norm = local_error_norm(state, new, step, atol, tol, last_acceleration if velocity else None)
            if norm <= 0:
                factor = GROW
            elif pi and norm <= 1.0:
                factor = SAFETY * norm ** -0.35 * max(last_norm, 1e-4) ** 0.2
            else:
                factor = SAFETY * norm ** -0.5
            factor = min(GROW, max(SHRINK, factor))
            if norm > 1.0 and step > H_MIN:
                rejected += 1
                h = max(H_MIN, step * min(factor, SAFETY))
                continue
            clipped = step < h
            last_acceleration = (new.v - state.v) / step
            last_norm = norm
            state = new  # the integrator's own output: its contact set warm-starts the next step
            steps += 1
            smallest = min(smallest, step)
            # a step clipped to land on a sample says nothing about a longer one growing
            h = min(h, step * factor) if clipped else step * factor
            h = min(h_max, max(H_MIN, h))
        errors.append(position_error(state.x, x_ref, model.size))
    wall = time.perf_counter() - start
    variant = ("x, v" if velocity else "x") + (", PI" if pi else "")
    return {"label": f"controlled tol = {tol:.0e} ({variant})", "error": max(errors), "wall": wall,
            "steps": steps, "rejected": rejected, "smallest_step": smallest, **_counters(integrator)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m softbody_app.bench.implicit_controller")
    p.add_argument("--n", type=int, default=10)
    p.add_argument("--duration", type=float, default=5.0)
    p.add_argument("--reference-dt", type=float, default=1 / 8000)
    p.add_argument("--tol", type=float, nargs="+", default=[1e-2, 3e-3, 1e-3, 3e-4])
    p.add_argument("--fixed", type=float, nargs="+", default=[1 / 60, 1 / 200, 1 / 1000])
    p.add_argument("--velocity", action="store_true", help="include the velocity error estimate")
    p.add_argument("--pi", action="store_true", help="PI step filter")
    a = p.parse_args(argv)
    model = plane_model(a.n)
    # compile the kernels before anything is timed
    ImplicitEuler(model).step(model.initial_state(), 1 / 60)
    reference = reference_samples(model, a.duration, a.reference_dt)
    print(f"plane preset, n = {a.n}, {a.duration:g} s; error = max over samples every "
          f"{SAMPLE_EVERY:g} s of RMS position error / edge against RK4 at dt = {a.reference_dt:.3g} s")
    print("| run | error | wall s | steps | rejected | Newton | CG |")
    print("|---|---|---|---|---|---|---|")
    runs = [fixed_run(model, dt, a.duration, reference) for dt in a.fixed]
    runs += [controlled_run(model, tol, a.duration, reference, velocity=a.velocity, pi=a.pi)
             for tol in a.tol]
    for r in runs:
        print(f"| {r['label']} | {r['error']:.3e} | {r['wall']:.2f} | {r['steps']} | {r['rejected']} | "
              f"{r['newton']} | {r['cg']} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
