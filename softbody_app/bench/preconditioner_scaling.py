"""Implicit Euler's cost against body size with each CG preconditioner, runs interleaved.

``python -m softbody_app.bench.preconditioner_scaling [--sizes 10 15 20 30] [--repeats 1]``
runs the landing and the same-jelly landing of the perf bench (``scaling_cases``) at 1/60 s,
single-threaded, each in its own process, with ``solver.coarse_level`` auto (today's
default), and multilevel, alternating so that a slow spell of the shared host hits both,
and prints Newton and CG iterations per step, CG work (CG iterations x particles), ms of
CPU time and of wall time per step and the fitted exponents p of cost ~ N^p.  The counts
repeat exactly; the times only compare within a run.  Its results: docs/implicit-solver.md,
"Scaling with body size".
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np

from .scaling_cases import SCALING_CASES, case_values

CASES = ("landing", "landing (same jelly)")
LEVELS = ("auto", "multilevel")

_RUN = """
import json, sys, time
from softbody_app.core import Simulation, load_preset
values = json.loads(sys.argv[1])
sim = Simulation.from_scene(load_preset(sys.argv[2]).with_values(values))
sim.integrator.step(sim.state, sim.dt)  # compile (cached kernels load) and warm the caches
sim.reset()
before = dict(sim.stats)
steps = int(round(float(sys.argv[3]) / sim.dt))
wall, cpu = time.perf_counter(), time.process_time()
sim.step(steps)
wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
st = {key: value - before.get(key, 0) for key, value in sim.stats.items()}
print(json.dumps({"particles": sim.model.num_particles, "steps": steps, "wall": wall, "cpu": cpu,
                  "newton": st["newton_iterations"], "cg": st["cg_iterations"],
                  "unconverged": st["unconverged_steps"]}))
"""


def run(case: str, n: int, level: str) -> dict:
    """One run of a scaling case at lattice size n with the given preconditioner, in a fresh
    single-threaded process."""
    preset, values, duration = SCALING_CASES[case]
    values_n = {**case_values(values, n), "body.n": n, "solver.integrator": "implicit-euler",
                "solver.dt": 1 / 60, "solver.coarse_level": level}
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", _RUN, json.dumps(values_n), preset, str(duration)],
                         capture_output=True, text=True, check=True, env=env)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    steps = r["steps"]
    return {"case": case, "n": n, "level": level, "particles": r["particles"],
            "newton_per_step": r["newton"] / steps, "cg_per_step": r["cg"] / steps,
            "cg_work_per_step": r["cg"] / steps * r["particles"],
            "cpu_ms_per_step": 1e3 * r["cpu"] / steps, "wall_ms_per_step": 1e3 * r["wall"] / steps,
            "unconverged": r["unconverged"]}


def exponent(rows, key) -> float:
    """p of a least-squares fit rows[key] ~ particles^p."""
    return float(np.polyfit(np.log([r["particles"] for r in rows]), np.log([r[key] for r in rows]), 1)[0])


def scaling(sizes=(10, 15, 20, 30), repeats=1) -> list[dict]:
    """Every (case, n, level) ``repeats`` times, levels alternating; times are medians."""
    runs: dict = {}
    for _ in range(repeats):
        for n in sizes:
            for case in CASES:
                for level in LEVELS:
                    runs.setdefault((case, n, level), []).append(run(case, n, level))
    rows = []
    for results in runs.values():
        row = dict(results[0])
        for key in ("cpu_ms_per_step", "wall_ms_per_step"):
            row[key] = float(np.median([r[key] for r in results]))
        rows.append(row)
    return rows


def format_table(rows) -> str:
    lines = ["| case | preconditioner | n | particles | Newton/step | CG/step | CG work/step | "
             "ms/step (CPU) | ms/step (wall) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['level']} | {r['n']} | {r['particles']} | {r['newton_per_step']:.2f} | "
                     f"{r['cg_per_step']:.1f} | {r['cg_work_per_step']:.3g} | {r['cpu_ms_per_step']:.1f} | "
                     f"{r['wall_ms_per_step']:.1f} |")
    lines.append("")
    for case in CASES:
        for level in LEVELS:
            sel = [r for r in rows if r["case"] == case and r["level"] == level]
            if len(sel) > 1:
                lines.append(f"{case}, {level}: p = {exponent(sel, 'cpu_ms_per_step'):.2f} (CPU ms), "
                             f"{exponent(sel, 'wall_ms_per_step'):.2f} (wall ms), Newton p = "
                             f"{exponent(sel, 'newton_per_step'):.2f}, CG work p = "
                             f"{exponent(sel, 'cg_work_per_step'):.2f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 15, 20, 30])
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args(argv)
    print(format_table(scaling(tuple(args.sizes), args.repeats)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
