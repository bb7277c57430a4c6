"""Error against cost: our integrators over dt sweeps, ``solve_ivp`` over tolerance sweeps.

Smooth case: the ``free`` preset (no contact, no gravity, undamped spinning cube) against
a DOP853 reference at rtol 1e-11.  The contact case is ``contact_precision``.
Cost is CPU seconds per simulated second on one thread (``timing.measure``: the minimum
over repeats); wall seconds are kept beside it.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from ..core import build_model, load_preset
from ..core.simulation import implicit_options
from ..core.stability import fastest_mode, stable_dt_limit
from .ode_system import BudgetExceeded, FlatSystem
from .reference import position_error, reference_final_state
from .timing import measure, run_adaptive, run_steps

#: errors below this are at the reference's own accuracy and are left out of order fits
ERROR_FLOOR = 1e-10


def start_steps(integrator: str, eigenvalue, duration: float, implicit_start_dt: float) -> int:
    """Steps of the largest dt in a sweep: the predicted stability limit (or the implicit start)."""
    limit = stable_dt_limit(integrator, eigenvalue)
    dt0 = implicit_start_dt if not math.isfinite(limit) else limit
    return max(1, math.ceil(duration / dt0 - 1e-9))


def observed_order(dts, errors, points: int = 3) -> float:
    """Slope of log(error) against log(dt) over the ``points`` smallest dts above the floor."""
    pairs = sorted((d, e) for d, e in zip(dts, errors) if np.isfinite(e) and e > ERROR_FLOOR)
    pairs = pairs[:points]
    if len(pairs) < 2:
        return float("nan")
    d, e = np.log([p[0] for p in pairs]), np.log([p[1] for p in pairs])
    return float(np.polyfit(d, e, 1)[0])


def _row(method, family, parameter, steps, timing, duration, error, status, **counts):
    """timing: {"cpu", "wall"} in s, or None (not run): cost is CPU s per simulated s."""
    cpu = timing["cpu"] if timing else None
    wall = timing["wall"] if timing else None
    row = {"method": method, "family": family, "parameter": parameter, "steps": steps,
           "cost_s_per_s": cpu / duration if cpu is not None else float("nan"),
           "wall_cost_s_per_s": wall / duration if wall is not None else float("nan"),
           "cpu_s": cpu, "wall_s": wall, "error": error, "status": status}
    for key in ("rhs_evaluations", "newton_iterations", "cg_iterations", "jacobian_evaluations",
                "lu_decompositions", "repeats"):
        row[key] = counts.get(key, "")
    return row


def sweep_ours(scene, config, integrators, progress, x_ref):
    """One row per (integrator, dt) on ``scene`` against the final reference positions."""
    model = build_model(scene)
    options = implicit_options(scene.solver)
    lam = fastest_mode(model)
    duration = config.wp_duration
    rows = []
    for name in integrators:
        steps0 = start_steps(name, lam, duration, config.wp_implicit_start_dt)
        shifted = steps0 * 2 ** config.wp_halvings > config.max_steps
        if shifted:
            # the limit is too small to sweep within the step budget (explicit Euler on an
            # undamped body is never strictly stable): shift the sweep up to fit it, so its
            # larger dts lie above the limit and show what happens there
            steps0 = max(1, config.max_steps // 2 ** config.wp_halvings)
        for k in range(config.wp_halvings + 1):
            steps = steps0 * 2 ** k
            dt = duration / steps
            progress.advance(f"work-precision: {name} dt={dt:.3g} s")
            limit = stable_dt_limit(name, lam)
            if steps > config.max_steps:
                rows.append(_row(name, "ours", dt, steps, None, duration, float("nan"),
                                 f"skipped: over {config.max_steps} steps"))
                continue
            r = run_steps(model, name, dt, steps, options, config.repeats)
            error = float("nan") if r["diverged"] else position_error(r["x"], x_ref, model.size)
            st = r["stats"]
            rows.append(_row(name, "ours", dt, steps, r, duration, error,
                             "diverged" if r["diverged"] else "ok",
                             rhs_evaluations=st.get("force_evaluations", ""),
                             newton_iterations=st.get("newton_iterations", ""),
                             cg_iterations=st.get("cg_iterations", ""), repeats=r["repeats"]))
            rows[-1]["predicted_limit"] = limit
            rows[-1]["sweep_shifted"] = shifted
    return rows


def adaptive_row(name, rtol, r, duration, error) -> dict:
    """A row of an adaptive run: parameter = rtol; its accepted and rejected steps."""
    st = r["stats"]
    row = _row(name, "ours", rtol, st.get("steps", ""), r, duration, error,
               "diverged" if r["diverged"] else "ok",
               rhs_evaluations=st.get("force_evaluations", ""), repeats=r["repeats"])
    row.update(adaptive=True, rtol=rtol, atol=r["atol"], rejected_steps=st.get("rejected_steps", ""),
               last_dt=st.get("last_dt", ""))
    return row


def adaptive_run(model, name, rtol, config, x_ref) -> dict:
    """One adaptive run's row, atol = rtol x the edge length."""
    duration = config.wp_duration
    # the whole run is one frame, as solve_ivp's t_eval=[duration]: no step is clipped to a frame
    r = run_adaptive(model, name, rtol, duration, duration, config.repeats)
    error = float("nan") if r["diverged"] else position_error(r["x"], x_ref, model.size)
    return adaptive_row(name, rtol, r, duration, error)


def _solve(system, method, rtol, duration):
    kwargs = {}
    if method in ("Radau", "BDF"):
        kwargs["jac"] = system.jacobian  # analytic, sparse: what a careful user would pass
    system.start_clock()
    return solve_ivp(system.rhs, (0.0, duration), system.initial_y(), method=method, rtol=rtol,
                     atol=rtol * 1e-2, t_eval=[duration], **kwargs)


def scipy_run(model, method, rtol, config, x_ref) -> dict:
    """One solve_ivp run's row (atol = rtol / 100), timed as ours (``measure``); status
    "over budget ..." when abandoned."""
    duration = config.wp_duration
    n = model.num_particles

    def once(system):
        try:
            return _solve(system, method, rtol, duration), False
        except BudgetExceeded:
            return None, True

    timing = measure(once, lambda: FlatSystem(model, budget_seconds=config.run_budget), config.repeats)
    sol, error, status = timing["first"], float("nan"), "ok"
    if sol is None:
        status = f"over budget ({config.run_budget:g} s)"
    elif not sol.success:
        status = f"failed: {sol.message}"
    if status == "ok":
        error = position_error(sol.y[:3 * n, -1].reshape(n, 3), x_ref, model.size)
    return _row(method, "scipy", rtol, "", timing if status == "ok" else None, duration, error, status,
                rhs_evaluations=getattr(sol, "nfev", "") if sol is not None else "",
                jacobian_evaluations=getattr(sol, "njev", "") if sol is not None else "",
                lu_decompositions=getattr(sol, "nlu", "") if sol is not None else "",
                repeats=timing["repeats"])


def sweep_tolerances(scene, config, adaptive, progress, x_ref):
    """Our adaptive runs and solve_ivp's over their rtol sweeps, interleaved: at each rtol,
    loosest first, every method once, so that the runs a ratio compares are timed within
    seconds of each other (the host's load changes over minutes).  A solve_ivp run over
    budget ends that method's sweep."""
    model = build_model(scene)
    duration = config.wp_duration
    over = set()
    rows = []
    for rtol in sorted(set(config.wp_adaptive_tolerances) | set(config.wp_tolerances), reverse=True):
        if rtol in config.wp_adaptive_tolerances:
            for name in adaptive:
                progress.advance(f"work-precision: {name} rtol={rtol:.0e}")
                rows.append(adaptive_run(model, name, rtol, config, x_ref))
        if rtol not in config.wp_tolerances:
            continue
        for method in config.scipy_methods:
            progress.advance(f"work-precision: solve_ivp {method} rtol={rtol:.0e}")
            if method in over:
                rows.append(_row(method, "scipy", rtol, "", None, duration, float("nan"),
                                 "skipped: a looser tolerance went over budget"))
                continue
            rows.append(scipy_run(model, method, rtol, config, x_ref))
            if rows[-1]["status"].startswith("over budget"):
                over.add(method)
    return rows


#: m/s; implicit Euler's Newton tolerance in the smooth sweep.  At the scene default
#: (1e-4 m/s) Newton's error, not the method's, sets the error of the finest dts (below
#: about 0.3 ms on the free preset); at 1e-7 the error is first order down to the last dt,
#: for a few per cent more cost
SMOOTH_NEWTON_TOLERANCE = 1e-7


def smooth_scene(config):
    return load_preset("free").with_values({"body.n": config.wp_n,
                                            "solver.newton_tolerance": SMOOTH_NEWTON_TOLERANCE})


def run_smooth(config, integrators, progress, cache_dir, adaptive=()):
    """All work-precision rows of the smooth case, the reference info and per-method orders.

    ``adaptive``: the error-controlled integrators, swept over rtol beside the dt sweeps."""
    scene = smooth_scene(config)
    progress.show("work-precision: reference solution (DOP853, rtol 1e-11)")
    x_ref, _v_ref, info = reference_final_state(scene, config.wp_duration, cache_dir)
    rows = sweep_ours(scene, config, integrators, progress, x_ref)
    rows += sweep_tolerances(scene, config, adaptive, progress, x_ref)
    orders = {}
    for name in integrators:
        mine = [r for r in rows if r["method"] == name]
        orders[name] = observed_order([r["parameter"] for r in mine], [r["error"] for r in mine])
    return {"rows": rows, "reference": info, "orders": orders, "scene": scene}


def smooth_task_count(config, integrators, adaptive=()) -> int:
    return (len(integrators) * (config.wp_halvings + 1) + len(adaptive) * len(config.wp_adaptive_tolerances)
            + len(config.scipy_methods) * len(config.wp_tolerances))
