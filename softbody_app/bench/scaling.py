"""ms per step and peak memory against particle count, with a fitted power law."""
from __future__ import annotations

import statistics
import time
import tracemalloc

import numpy as np

from ..core import Simulation, SimulationDiverged, build_model, load_preset
from ..core.simulation import implicit_options

SCALING_DT = 0.001  #: s; stable for every integrator on the plane preset (K = 2000, D = 60)
FIT_FROM_PARTICLES = 500  #: fit the exponent on N >= this: smaller bodies are call-overhead bound


#: the plane preset's cube placed flat and at rest 5 mm above the plane: it touches down
#: after 32 ms, so every integrator is timed in contact (dropped from the preset's
#: height, the timed steps were free flight, which costs implicit Euler no Newton step)
SCALING_PLACEMENT = {"body.center": [0.0, 1.005, 0.0], "body.rotation": 0.0,
                     "body.velocity": [0.0, 0.0, 0.0], "body.angular_velocity": [0.0, 0.0, 0.0]}
TOUCHDOWN_STEPS = 40  #: untimed steps before the timing: the 5 mm fall takes 32 of them


def scaling_scene(n):
    return load_preset("plane").with_values({"body.n": n, **SCALING_PLACEMENT})


def time_steps(model, integrator, options, seconds) -> dict:
    """Median ms per step over chunks of steps filling about ``seconds`` of wall time."""
    sim = Simulation(model, integrator, SCALING_DT, **options)
    # untimed: first-call costs (caches) are not per-step costs, and the chunk size below
    # must come from a step in contact, not from a far cheaper one in free flight
    sim.step(TOUCHDOWN_STEPS)
    start = time.perf_counter()
    sim.step(1)
    one = max(time.perf_counter() - start, 1e-6)
    chunk = max(1, int(seconds / 5 / one))
    per_step = [one]
    spent = one
    try:
        while spent < seconds or len(per_step) < 3:
            start = time.perf_counter()
            sim.step(chunk)
            wall = time.perf_counter() - start
            spent += wall
            per_step.append(wall / chunk)
    except SimulationDiverged:
        pass
    return {"ms_per_step": 1e3 * statistics.median(per_step), "steps_timed": sim.steps - TOUCHDOWN_STEPS}


def peak_memory(scene, integrator, options) -> float:
    """MB: tracemalloc peak (Python and numpy allocations) of building the model and 2 steps."""
    tracemalloc.start()
    try:
        model = build_model(scene)
        sim = Simulation(model, integrator, SCALING_DT, **options)
        sim.step(2)
        _current, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak / 2 ** 20


def fit_exponent(particles, ms) -> float:
    """Slope of log(ms per step) against log(N) on bodies of at least FIT_FROM_PARTICLES."""
    pts = [(p, m) for p, m in zip(particles, ms) if p >= FIT_FROM_PARTICLES and m > 0]
    if len(pts) < 2:
        pts = [(p, m) for p, m in zip(particles, ms) if m > 0]
    if len(pts) < 2:
        return float("nan")
    return float(np.polyfit(np.log([p for p, _ in pts]), np.log([m for _, m in pts]), 1)[0])


def run_scaling(config, integrators, progress):
    rows = []
    for n in config.scaling_n:
        scene = scaling_scene(n)
        model = build_model(scene)
        options = implicit_options(scene.solver)
        for name in integrators:
            progress.show(f"scaling: n={n} ({model.num_particles} particles) {name}")
            t = time_steps(model, name, options, config.scaling_seconds)
            mem = peak_memory(scene, name, options)
            rows.append({"n": n, "particles": model.num_particles, "springs": model.num_springs,
                         "integrator": name, "ms_per_step": t["ms_per_step"],
                         "steps_timed": t["steps_timed"], "peak_memory_mb": mem})
            progress.advance()
    exponents = {}
    for name in integrators:
        mine = [r for r in rows if r["integrator"] == name]
        exponents[name] = fit_exponent([r["particles"] for r in mine], [r["ms_per_step"] for r in mine])
    # scenes of several bodies beside the cube rows (the fit above is the cube's alone)
    from .scaling_scenes import run_scene_scaling

    scenes = run_scene_scaling(config, integrators, progress, rows)
    return {"rows": rows, "exponents": exponents, "scenes": scenes}


def scaling_task_count(config, integrators):
    from .scaling_scenes import scene_task_count

    return len(config.scaling_n) * len(integrators) + scene_task_count(config, integrators)
