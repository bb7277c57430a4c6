"""Largest stable dt by bisection, next to the limit predicted from the fastest mode.

A run is stable when, over its whole duration, it stays finite (no SimulationDiverged),
its total energy never rises above the initial total by more than ``energy_tolerance``
times the energy scale (dampers and contact only take energy away, and gravity's work is
inside the total), and no particle penetrates a collider deeper than the contact tolerance.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..core import Simulation, SimulationDiverged, build_model, energies, load_preset
from ..core.simulation import implicit_options

CHECKS_PER_RUN = 200  #: energy and penetration are checked this many times per run


class Failure(NamedTuple):
    """Why and when (s) a run counted as unstable."""
    reason: str
    time: float

    def __str__(self):
        return f"{self.reason} at t = {self.time:.3f} s"


def first_contact_time(model) -> float:
    """s: when the lowest particle reaches a collider in free fall from rest (inf if never)."""
    g = float(np.linalg.norm(model.gravity))
    if not model.colliders or g == 0 or np.abs(model.initial_velocities).max() > 0:
        return float("inf")
    gap = min(float(np.min(c.signed_distance(model.rest_positions))) for c in model.colliders)
    return math.sqrt(2 * max(gap, 0.0) / g)


def energy_scale(model, state) -> float:
    """J: the larger of |E_total|, kinetic + spring, and M |g| times the edge length."""
    e = energies(model, state)
    weight = float(np.sum(model.mass)) * float(np.linalg.norm(model.gravity)) * model.size
    return max(abs(e["total"]), e["kinetic"] + e["spring"], weight, 1.0)


def check_run(model, integrator, dt, duration, options, energy_tolerance) -> Failure | None:
    """None if the run is stable, else why not and when."""
    sim = Simulation(model, integrator, dt, **options)
    steps = int(round(duration / dt))
    e0 = sim.energies()["total"]
    allowed = e0 + energy_tolerance * energy_scale(model, sim.state)
    chunk = max(1, steps // CHECKS_PER_RUN)
    try:
        for _ in sim.steps_in_chunks(steps, chunk):
            total = sim.energies()["total"]
            if not total <= allowed:
                return Failure(f"energy rose by {total - e0:.3g} J", sim.time)
            depth = sim.max_penetration()
            if depth > model.contact.tolerance:
                return Failure(f"penetration {depth:.3g} m", sim.time)
    except SimulationDiverged as exc:
        return Failure("diverged", exc.time)
    return None


def bisect_stable_dt(model, integrator, predicted, duration, options, config, progress=None,
                     label="") -> dict:
    """Largest stable dt (s) to relative precision ``config.stab_precision``.

    Brackets from the predicted limit by factors of 2 (up to dt = 0.1 s, and down to
    dt = duration / stab_max_steps), then bisects geometrically.  ``bound`` is '' for a
    bracketed value, '>=' when the largest dt tried was stable, '<' when the smallest failed.
    """
    dt_min = duration / config.stab_max_steps
    runs = 0

    def stable(dt):
        nonlocal runs
        runs += 1
        if progress is not None:
            progress.show(f"stability: {label} {integrator} dt={dt:.3g} s")
        return check_run(model, integrator, dt, duration, options, config.energy_tolerance)

    start = min(max(predicted, dt_min), 0.1)
    why = stable(start)
    if not why:
        lo, hi, reason = start, None, None
        while lo * 2 <= 0.1:
            trial = lo * 2
            why = stable(trial)
            if why:
                hi, reason = trial, why
                break
            lo = trial
        if hi is None:
            return {"measured": lo, "bound": ">=", "unstable_at": float("nan"), "runs": runs,
                    "failure": "", "failure_time": float("nan")}
    else:
        hi, reason, lo = start, why, None
        trial = start
        while trial / 2 >= dt_min * (1 - 1e-9):
            trial /= 2
            why = stable(trial)
            if not why:
                lo = trial
                break
            hi, reason = trial, why
        if lo is None:
            return {"measured": hi, "bound": "<", "unstable_at": hi, "runs": runs,
                    "failure": str(reason), "failure_time": reason.time}
    while hi / lo > 1 + config.stab_precision:
        mid = math.sqrt(lo * hi)
        why = stable(mid)
        if why:
            hi, reason = mid, why
        else:
            lo = mid
    return {"measured": lo, "bound": "", "unstable_at": hi, "runs": runs, "failure": str(reason),
            "failure_time": reason.time}


def implicit_ladder(model, integrator, duration, options, config, progress=None, label="") -> dict:
    """Implicit Euler has no limit to bisect: run every dt of the ladder and report them all."""
    results = {}
    for dt in config.implicit_ladder:
        if progress is not None:
            progress.show(f"stability: {label} {integrator} dt={dt:.3g} s")
        results[dt] = check_run(model, integrator, dt, duration, options, config.energy_tolerance)
    stable = [dt for dt, why in results.items() if not why]
    all_ok = len(stable) == len(results)
    unstable = [dt for dt, why in results.items() if why]
    return {"measured": max(stable) if stable else float("nan"), "bound": ">=" if all_ok else "",
            "unstable_at": min(unstable) if unstable else float("nan"), "runs": len(results),
            "failure": "; ".join(f"{dt:g}: {w}" for dt, w in results.items() if w),
            "failure_time": results[min(unstable)].time if unstable else float("nan"),
            "ladder": {dt: str(w) if w else "" for dt, w in results.items()}}


def measure(scene, integrator, config, progress=None, label="") -> dict:
    model = build_model(scene)
    options = implicit_options(scene.solver)
    sim = Simulation(model, "rk4", 0.001)
    predicted = sim.stable_dt_limit(integrator)
    lam = sim.fastest_mode()
    if integrator == "implicit-euler":
        out = implicit_ladder(model, integrator, config.stab_duration, options, config, progress, label)
    else:
        out = bisect_stable_dt(model, integrator, predicted, config.stab_duration, options, config,
                               progress, label)
    out.update({"integrator": integrator, "predicted": predicted,
                "eigenvalue_re": lam.real, "eigenvalue_im": lam.imag,
                "first_contact_time": first_contact_time(model)})
    if np.isfinite(predicted) and out["measured"] == out["measured"]:
        out["ratio"] = out["measured"] / predicted
    else:
        out["ratio"] = float("nan")
    return out


def run_presets(config, integrators, progress):
    rows = []
    for preset in config.stab_presets:
        scene = load_preset(preset).with_values({"body.n": config.stab_n})
        for name in integrators:
            row = measure(scene, name, config, progress, preset)
            row["preset"] = preset
            rows.append(row)
            progress.advance(f"stability: {preset} {name} done")
    return rows


def hard_scene(config, stiffness, damping):
    values = {"body.n": config.hard_n}
    for kind in ("structural", "shear", "bending"):
        values[f"springs.{kind}.stiffness"] = stiffness
        values[f"springs.{kind}.damping"] = damping
    return load_preset("plane").with_values(values)


def run_hard_cases(config, integrators, progress):
    rows = []
    for k in config.hard_stiffness:
        for d in config.hard_damping:
            scene = hard_scene(config, k, d)
            for name in integrators:
                row = measure(scene, name, config, progress, f"K={k:g} D={d:g}")
                row.update({"stiffness": k, "damping": d})
                rows.append(row)
                progress.advance(f"stability: K={k:g} D={d:g} {name} done")
    return rows


def run_implicit_damping(config, progress, reference_dt=0.001):
    """Energy against time for implicit Euler at several dt on the undamped free scene.

    RK4 at ``reference_dt`` runs alongside as the energy-conserving yardstick.
    """
    scene = load_preset("free").with_values({"body.n": config.damping_n})
    model = build_model(scene)
    options = implicit_options(scene.solver)
    curves = []
    runs = [("implicit-euler", dt) for dt in config.damping_dts] + [("rk4", reference_dt)]
    for name, dt in runs:
        progress.show(f"implicit damping: {name} dt={dt:g} s")
        sim = Simulation(model, name, dt, **options)
        steps = int(round(config.damping_duration / dt))
        every = max(1, steps // 200)
        t, e = [0.0], [sim.energies()["total"]]
        status = "ok"
        try:
            for _ in sim.steps_in_chunks(steps, every):
                t.append(sim.time)
                e.append(sim.energies()["total"])
        except SimulationDiverged as exc:
            status = str(exc)
        curves.append({"integrator": name, "dt": dt, "t": np.array(t), "energy": np.array(e),
                       "status": status})
        progress.advance()
    return curves


def preset_task_count(config, integrators):
    return len(config.stab_presets) * len(integrators)


def hard_task_count(config, integrators):
    return len(config.hard_stiffness) * len(config.hard_damping) * len(integrators)
