"""Timed runs of our integrators: CPU and wall time, each the minimum over repeats.

Another process on a shared host can only add time to a run, never remove it, so the
minimum over repeats is the estimate least affected by load; CPU time of this process
(``time.process_time``; the bench runs its kernels on one thread) does not count the time
the process waits for a core at all.  A run is repeated until its repeats add up to
``MIN_TOTAL_SECONDS`` of CPU time or ``max_repeats`` runs, whichever comes first.
"""
from __future__ import annotations

import time

from ..core import Simulation, SimulationDiverged
from ..core.simulation import is_adaptive

#: s of CPU time: repeats of a run stop once they add up to this
MIN_TOTAL_SECONDS = 1.0
#: the most repeats of one run (the config's ``repeats`` may ask for fewer)
MAX_REPEATS = 5


def measure(run_once, prepare=None, max_repeats: int = MAX_REPEATS, min_total: float = MIN_TOTAL_SECONDS,
            cpu_clock=time.process_time, wall_clock=time.perf_counter) -> dict:
    """Time ``run_once(prepare())`` repeatedly: {"cpu", "wall" (s, each the minimum over the
    repeats), "repeats", "first" (the first call's value)}.

    ``prepare`` (untimed; None: no argument) builds what one call consumes, a fresh
    simulation.  ``run_once`` returns ``(value, stop)``; a truthy stop (a divergence, which a
    repeat would only reproduce) ends the repeats, as do CPU times adding up to
    ``min_total`` s and ``max_repeats`` calls."""
    cpus, walls, first = [], [], None
    while True:
        argument = prepare() if prepare is not None else None
        wall0, cpu0 = wall_clock(), cpu_clock()
        value, stop = run_once(argument) if prepare is not None else run_once()
        cpu, wall = cpu_clock() - cpu0, wall_clock() - wall0
        if not cpus:
            first = value
        cpus.append(cpu)
        walls.append(wall)
        if stop or sum(cpus) >= min_total or len(cpus) >= max(1, max_repeats):
            break
    return {"cpu": min(cpus), "wall": min(walls), "repeats": len(cpus), "first": first}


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
    """Run ``run(sim)`` on fresh simulations from ``make_simulation()`` (built untimed): CPU
    and wall time (s) by ``measure``, and the final state and counters of the first run."""
    def once(sim):
        try:
            run(sim)
        except SimulationDiverged as exc:
            return (sim, str(exc)), True
        return (sim, ""), False

    timing = measure(once, make_simulation, repeats)
    sim, diverged = timing["first"]
    return {"x": sim.state.x.copy(), "v": sim.state.v.copy(), "stats": dict(sim.stats),
            "diverged": diverged, "steps_done": sim.steps, "t": sim.state.t, **extra,
            "cpu": timing["cpu"], "wall": timing["wall"], "repeats": timing["repeats"]}


def run_steps(model, integrator: str, dt: float, steps: int, options: dict, repeats: int = 1) -> dict:
    """Run ``steps`` steps from the initial state, timed by ``measure`` (at most ``repeats`` runs).

    Returns cpu and wall (s), the final state x, v, the counters of one run (``sim.stats``) and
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
