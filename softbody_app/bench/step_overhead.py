"""What an adaptive step costs beyond its force evaluations: ours against ``solve_ivp``'s.

Both sides integrate the smooth case of the work-precision bench (the ``free`` preset,
n = 10, 1 s) with the same pair (dopri5 / RK45, dop853 / DOP853) on the same compiled spring
kernel.  The spring kernel alone (``spring_forces.internal_forces``) is timed first; a run's
overhead is its CPU time less its evaluations times that, per step attempted (accepted and
rejected; SciPy's from its evaluations: 6 per RK45 step, 12 per DOP853 step, FSAL) and per
evaluation.  It holds everything else: a / m + g, the stage sums, the error norm, the
controller and, for SciPy, its Python per step and per call.  CPU time, the minimum over
repeats (``timing.measure``).  Our tolerances are the bench's (atol = rtol x the edge);
SciPy's too (atol = rtol / 100): only the per-step cost is compared here, not the error.

``python -m softbody_app.bench.step_overhead [n]``
"""
from __future__ import annotations

import sys

import numpy as np
from scipy.integrate import solve_ivp

from ..core import Simulation, build_model, parallel
from ..core.spring_forces import internal_forces
from .config import FULL
from .ode_system import FlatSystem
from .timing import measure, tolerance_scale
from .work_precision import smooth_scene

#: (ours, SciPy's, SciPy's evaluations per step)
PAIRS = (("dopri5", "RK45", 6), ("dop853", "DOP853", 12))
TOLERANCES = (1e-4, 1e-7, 1e-8)
KERNEL_CALLS = 200


def kernel_seconds(model) -> float:
    """CPU s of one spring-force evaluation on the model's initial state."""
    state = model.initial_state()
    force = np.zeros_like(state.x)

    def calls():
        for _ in range(KERNEL_CALLS):
            internal_forces(model, state.x, state.v, out=force)
        return None, False

    calls()
    return measure(calls)["cpu"] / KERNEL_CALLS


def overhead_rows(model, tolerances=TOLERANCES, duration: float = 1.0) -> list[dict]:
    """One row per (pair, rtol): evaluations, steps, CPU s and overhead (s per step and per
    evaluation) of ours and SciPy's."""
    kernel = kernel_seconds(model)
    rows = []
    for rtol in tolerances:
        for ours, theirs, per_step in PAIRS:
            def run(sim):
                sim.advance(duration)
                return sim, False

            a = measure(run, lambda: Simulation(model, ours, dt=duration, rtol=rtol,
                                                 atol=rtol * tolerance_scale(model)))
            st = a["first"].stats
            ev, steps = st["force_evaluations"], st["steps"] + st["rejected_steps"]

            def solve(system):
                return solve_ivp(system.rhs, (0.0, duration), system.initial_y(), method=theirs,
                                 rtol=rtol, atol=rtol * 1e-2, t_eval=[duration]), False

            b = measure(solve, lambda: FlatSystem(model))
            sev = b["first"].nfev
            ssteps = (sev - 2) / per_step  # two evaluations for the first step's choice
            for side, name, cpu, e, s in (("ours", ours, a["cpu"], ev, steps),
                                          ("scipy", theirs, b["cpu"], sev, ssteps)):
                rest = cpu - e * kernel
                rows.append({"rtol": rtol, "family": side, "method": name, "evaluations": e,
                             "steps": s, "cpu_s": cpu, "kernel_s": kernel,
                             "overhead_per_step_s": rest / s, "overhead_per_evaluation_s": rest / e})
    return rows


def table(rows) -> list[str]:
    kernel = rows[0]["kernel_s"] if rows else float("nan")
    out = [f"spring kernel alone: {1e6 * kernel:.0f} us per evaluation", "",
           "| rtol | method | evaluations | steps | CPU s | overhead us/step | overhead us/evaluation |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        label = r["method"] if r["family"] == "ours" else f"solve_ivp {r['method']}"
        out.append(f"| {r['rtol']:.0e} | {label} | {r['evaluations']} | {r['steps']:.0f} | "
                   f"{r['cpu_s']:.3f} | {1e6 * r['overhead_per_step_s']:.0f} | "
                   f"{1e6 * r['overhead_per_evaluation_s']:.0f} |")
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    n = int(argv[0]) if argv else FULL.wp_n
    parallel.set_default_threads(1)
    model = build_model(smooth_scene(FULL).with_values({"body.n": n}))
    print("\n".join(table(overhead_rows(model))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
