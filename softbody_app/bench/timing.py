"""Timed runs of our integrators: wall time as the median of repeats, work counters kept."""
from __future__ import annotations

import statistics
import time

from ..core import Simulation, SimulationDiverged
from ..core.simulation import is_adaptive

#: runs shorter than this (s) are repeated to take a median; longer ones are timed once
REPEAT_BELOW_SECONDS = 1.0


def available_integrators(names) -> tuple:
    """The integrators the core has now (implicit Euler may not be built yet)."""
    out = []
    for name in names:
        if name == "implicit-euler":
            try:
                from ..core import implicit_euler  # noqa: F401
            except ImportError:
                continue
        out.append(name)
    return tuple(out)


def _timed(make_simulation, run, repeats: int, **extra) -> dict:
    """Run ``run(sim)`` on fresh simulations from ``make_simulation()``: the median wall time
    (s) of up to ``repeats`` runs, and the final state and counters of the first."""
    walls = []
    result = {}
    for attempt in range(max(1, repeats)):
        sim = make_simulation()
        start = time.perf_counter()
        diverged = ""
        try:
            run(sim)
        except SimulationDiverged as exc:
            diverged = str(exc)
        wall = time.perf_counter() - start
        walls.append(wall)
        if attempt == 0:
            result = {"x": sim.state.x.copy(), "v": sim.state.v.copy(), "stats": dict(sim.stats),
                      "diverged": diverged, "steps_done": sim.steps, "t": sim.state.t, **extra}
        if diverged or wall >= REPEAT_BELOW_SECONDS:
            break
    result["wall"] = statistics.median(walls)
    result["repeats"] = len(walls)
    return result


def run_steps(model, integrator: str, dt: float, steps: int, options: dict, repeats: int = 1) -> dict:
    """Run ``steps`` steps from the initial state; median wall time (s) of up to ``repeats``.

    Returns wall, the final state x, v, the counters of one run (``sim.stats``) and
    ``diverged`` (the SimulationDiverged message, or "").
    """
    return _timed(lambda: Simulation(model, integrator, dt, **options), lambda sim: sim.step(steps),
                  repeats)


def available_adaptive(names) -> tuple:
    """The adaptive (error-controlled) integrators among ``names``."""
    return tuple(name for name in names if is_adaptive(name))


def tolerance_scale(model) -> float:
    """m: atol = rtol x this, for positions in m and velocities in m/s alike: the body's
    edge length, so rtol reads as a fraction of the body's size (per second for speeds)."""
    return float(model.size)


def run_adaptive(model, integrator: str, rtol: float, duration: float, dt: float,
                 repeats: int = 1, **options) -> dict:
    """Advance an adaptive integrator to ``duration`` s at ``rtol`` (atol = rtol x the
    ``tolerance_scale``); ``dt`` is its first trial step and upper bound.  The same dict
    as ``run_steps``, with ``atol``."""
    atol = rtol * tolerance_scale(model)
    return _timed(lambda: Simulation(model, integrator, dt, rtol=rtol, atol=atol, **options),
                  lambda sim: sim.advance(duration), repeats, atol=atol)
