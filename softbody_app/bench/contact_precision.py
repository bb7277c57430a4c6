"""Contact work-precision: error against cost on a drop with impact, bounce and sliding friction.

The scene (``drop_scene``): the plane preset's cube, tilted 30 degrees about (1, 0, 1), its
lowest corner 0.85 m above the plane, thrown sideways at 2 m/s; it lands on a corner at
about 0.42 s (4.1 m/s, so it bounces), rocks down onto its bottom face and slides under
friction, 1 s in all.  The reference is RK4 at a dt far below every sweep's (1/32 ms by
default), checked against midpoint at twice that dt: the distance between the two is the
reference's own error, printed with the table.  Error: RMS particle position error at the
final time over the edge length.  Cost: CPU seconds per simulated second (one thread; wall
seconds kept beside it).

``python -m softbody_app.bench.contact_precision [n]`` prints the sweep and, for the
issue's protocol, each method against itself at dt / 8 (docs/contact.md).
"""
from __future__ import annotations

import sys


from ..core import build_model, load_preset
from ..core.simulation import implicit_options
from .reference import position_error
from .timing import run_adaptive, run_steps
from .work_precision import observed_order

#: the drop: on top of the plane preset (n, rotation 30 degrees about (1, 0, 1), K, D, e, mu)
DROP = {"body.center": [0.0, 3.0, 0.0], "body.velocity": [2.0, 0.0, 0.0]}
REFERENCE_METHOD = "rk4"
CHECK_METHOD = "midpoint"


def drop_scene(n: int = 6):
    return load_preset("plane").with_values({"body.n": n, **DROP})


def sweep_dts(start: float, halvings: int) -> list[float]:
    return [start / 2 ** k for k in range(halvings + 1)]


def _steps(duration, dt) -> int:
    return max(1, int(round(duration / dt)))


def reference(model, duration: float, dt: float, options: dict) -> dict:
    """The converged reference's final positions, and its own error estimate (``check_error``)."""
    ref = run_steps(model, REFERENCE_METHOD, duration / _steps(duration, dt), _steps(duration, dt), options)
    check = run_steps(model, CHECK_METHOD, 2 * dt, _steps(duration, 2 * dt), options)
    if ref["diverged"] or check["diverged"]:
        raise RuntimeError(f"contact reference diverged: {ref['diverged'] or check['diverged']}")
    return {"x": ref["x"], "dt": dt, "method": REFERENCE_METHOD, "wall_seconds": ref["wall"],
            "check": f"{CHECK_METHOD} at dt = {2 * dt:.3g} s",
            "check_error": position_error(check["x"], ref["x"], model.size)}


def run_contact(config, integrators, progress, adaptive=()) -> dict:
    """Rows (integrator, dt, error, cost), the observed orders and the reference's info;
    ``adaptive``: error-controlled integrators run over rtol beside the dt sweeps."""
    scene = drop_scene(config.contact_n)
    model = build_model(scene)
    options = implicit_options(scene.solver)
    duration = config.contact_duration
    progress.advance(f"contact: reference {REFERENCE_METHOD} dt={config.contact_reference_dt:.3g} s")
    ref = reference(model, duration, config.contact_reference_dt, options)
    starts = dict(config.contact_start_dt)
    rows, orders = [], {}
    for name in integrators:
        dts = sweep_dts(starts[name], config.contact_halvings)
        errors = []
        for dt in dts:
            progress.advance(f"contact: {name} dt={dt:.3g} s")
            steps = _steps(duration, dt)
            r = run_steps(model, name, duration / steps, steps, options, config.repeats)
            error = float("nan") if r["diverged"] else position_error(r["x"], ref["x"], model.size)
            errors.append(error)
            st = r["stats"]
            rows.append({"method": name, "dt": duration / steps, "steps": steps, "error": error,
                         "status": "diverged" if r["diverged"] else "ok",
                         "cost_s_per_s": r["cpu"] / duration, "wall_cost_s_per_s": r["wall"] / duration,
                         "cpu_s": r["cpu"], "wall_s": r["wall"],
                         "rhs_evaluations": st.get("force_evaluations", ""),
                         "newton_iterations": st.get("newton_iterations", ""),
                         "cg_iterations": st.get("cg_iterations", ""), "repeats": r["repeats"]})
        # the three smallest dts: events (impacts, stick-slip) make the coarse end irregular
        orders[name] = observed_order(dts, errors, points=3)
    rows += sweep_adaptive(model, config, adaptive, progress, ref)
    return {"rows": rows, "orders": orders, "reference": ref, "scene": scene}


def sweep_adaptive(model, config, names, progress, ref) -> list[dict]:
    """The adaptive runs of the drop over ``contact_adaptive_tolerances``; ``dt`` is their
    mean accepted step (duration / steps), for the error-against-dt panel.  Their first trial
    step and upper bound is the whole run, one frame, as in the smooth case: a frame of dt
    clips a step at every frame's end and bounds nothing the controller needs."""
    duration = config.contact_duration
    rows = []
    for name in names:
        for rtol in config.contact_adaptive_tolerances:
            progress.advance(f"contact: {name} rtol={rtol:.0e}")
            r = run_adaptive(model, name, rtol, duration, duration, config.repeats)
            error = float("nan") if r["diverged"] else position_error(r["x"], ref["x"], model.size)
            st = r["stats"]
            steps = st.get("steps", 0)
            rows.append({"method": name, "dt": duration / steps if steps else float("nan"),
                         "steps": steps, "error": error,
                         "status": "diverged" if r["diverged"] else "ok",
                         "cost_s_per_s": r["cpu"] / duration, "wall_cost_s_per_s": r["wall"] / duration,
                         "cpu_s": r["cpu"], "wall_s": r["wall"],
                         "rhs_evaluations": st.get("force_evaluations", ""),
                         "newton_iterations": "", "cg_iterations": "", "repeats": r["repeats"],
                         "adaptive": True, "rtol": rtol, "atol": r["atol"],
                         "rejected_steps": st.get("rejected_steps", ""),
                         "last_dt": st.get("last_dt", "")})
    return rows


def contact_task_count(config, integrators, adaptive=()) -> int:
    return (1 + len(integrators) * (config.contact_halvings + 1)
            + len(adaptive) * len(config.contact_adaptive_tolerances))


def self_convergence(model, name, dts, duration=1.0, factor=8, options=None):
    """The issue's protocol: each dt's error against the same method at dt / ``factor``."""
    options = options or {}
    errors, finest = [], None
    for dt in dts:
        x = run_steps(model, name, dt, _steps(duration, dt), options)["x"]
        finest = run_steps(model, name, dt / factor, _steps(duration, dt / factor), options)["x"]
        errors.append(position_error(x, finest, model.size))
    return errors, finest


def main(argv=None) -> int:
    """Print the contact sweep against the reference and the self-convergence orders."""
    from .config import QUICK
    from .progress import Progress

    argv = sys.argv[1:] if argv is None else argv
    n = int(argv[0]) if argv else 6
    config = QUICK.__class__(**{**QUICK.__dict__, "contact_n": n, "repeats": 1})
    names = ("explicit-euler", "midpoint", "rk4", "implicit-euler")
    result = run_contact(config, names, Progress(0, enabled=False))
    ref = result["reference"]
    print(f"tilted drop, n = {n}, {config.contact_duration:g} s; reference {ref['method']} at "
          f"dt = {ref['dt']:.3g} s ({ref['check']} is {ref['check_error']:.1e} of the edge from it)")
    print("| integrator | dts (s) | error / edge against the reference | observed order (3 smallest dts) |")
    print("|---|---|---|---|")
    for name in names:
        rows = [r for r in result["rows"] if r["method"] == name]
        dts = ", ".join(f"{r['dt']:.3g}" for r in rows)
        errors = ", ".join(f"{r['error']:.2e}" for r in rows)
        print(f"| {name} | {dts} | {errors} | {result['orders'][name]:.2f} |")
    print("\nagainst itself at dt / 8 (the issue's protocol):")
    model = build_model(result["scene"])
    options = implicit_options(result["scene"].solver)
    finest = {}
    for name, dts in SELF_DTS.items():
        errors, finest[name] = self_convergence(model, name, dts, config.contact_duration, 8, options)
        fit = observed_order(dts, errors, points=len(dts))
        print(f"| {name} | {', '.join(f'{d:.3g}' for d in dts)} | {', '.join(f'{e:.2e}' for e in errors)} "
              f"| {fit:.2f} |")
    for name, x in finest.items():
        print(f"{name} finest (dt = {SELF_DTS[name][-1] / 8:.3g} s) against the reference: "
              f"{position_error(x, ref['x'], model.size):.2e} of the edge")
    return 0


#: the self-convergence dts of ``main`` (each also runs at dt / 8)
SELF_DTS = {"explicit-euler": [5e-4, 2.5e-4, 1.25e-4], "midpoint": [2e-3, 1e-3, 5e-4],
            "rk4": [2e-3, 1e-3, 5e-4], "implicit-euler": [4e-3, 2e-3, 1e-3]}


if __name__ == "__main__":
    sys.exit(main())
