"""One sweep point: run its scene with the core's ``Simulation`` and measure the run.

This is what every executor calls, in whatever process it runs, so a point's record depends
on its scene alone: the run is deterministic, and only ``wall_seconds`` differs between runs.
"""
from __future__ import annotations

import time

from ..bench.stability import energy_scale
from ..core import Simulation, SimulationDiverged, load_preset
from ..core.preflight import whole_steps
from .columns import RECORD_COLUMNS


_warm = set()


def warm_up(integrator: str) -> None:
    """Load the integrator's compiled kernels once per process, before any point is timed."""
    if integrator in _warm:
        return
    scene = load_preset("plane").with_values({"body.n": 3, "solver.integrator": integrator})
    sim = Simulation.from_scene(scene)
    sim.step(2)
    sim.energies()
    sim.max_penetration()
    _warm.add(integrator)


def run_point(task) -> dict:
    """The record of one point; ``task`` is ``(index, scene)``.  Never raises for a bad point."""
    index, scene = task
    record = dict.fromkeys(RECORD_COLUMNS)
    record["index"] = index
    try:
        warm_up(scene.solver.integrator)
    except Exception:  # noqa: BLE001 - the point's own run reports what is wrong
        pass
    start = time.perf_counter()
    try:
        _measure(scene, record)
    except Exception as exc:  # noqa: BLE001 - a failing point is a row, never a crash of the sweep
        message = " ".join(str(exc).split()) or "no message"
        record.update(status="error", error=f"{type(exc).__name__}: {message}")
    record["wall_seconds"] = time.perf_counter() - start
    return record


def _measure(scene, record: dict) -> None:
    sim = Simulation.from_scene(scene)
    sim.threads = scene.solver.threads or 1  # one thread a point unless asked: the workers fill the cores
    model = sim.model
    e_start = sim.energies()["total"]
    scale = energy_scale(model, sim.state)
    e_max = e_start
    deepest = sim.max_penetration()
    steps = whole_steps(scene.solver.duration, scene.solver.dt)[0]  # as simulate counts them
    diverged = None
    try:
        # every step, so the maxima are over the whole run: it costs about a third of an explicit
        # Euler step on the default cube (0.14-0.19 ms energy, 0.04-0.07 penetration, 0.51-0.60 step)
        for _state in sim.steps_in_chunks(steps, 1):
            e_max = max(e_max, sim.energies()["total"])
            deepest = max(deepest, sim.max_penetration())
    except SimulationDiverged as exc:
        diverged = exc
    energy = sim.energies()
    stats = sim.stats
    record.update(
        status="diverged" if diverged else "ok",
        diverged=diverged is not None,
        diverged_at=diverged.time if diverged else None,
        suggested_dt=diverged.suggested_dt if diverged else None,
        steps=sim.steps,
        sim_seconds=sim.time,
        max_penetration=deepest,
        energy_start=e_start,
        energy_final_rel=(energy["total"] - e_start) / scale,
        energy_max_rel=(e_max - e_start) / scale,
        kinetic_final=energy["kinetic"],
        newton_iterations=stats.get("newton_iterations"),
        cg_iterations=stats.get("cg_iterations"),
    )
