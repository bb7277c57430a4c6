"""Per-step cost of every integrator on the default scene, against a fused compiled loop.

``python -m softbody_app.bench.perf`` (or ``softbody bench --only perf``) prints the
issue-6 table: ms per step (the median of passes spread over the run, each after
warm-up, contact included), the
per-frame cost at 60 Hz, implicit Euler's cost per Newton iteration and its scaling
with particle count, start-up time and peak memory, and the ratio to a single fused
numba loop (one force evaluation plus an Euler update with plane contact), which is
the floor a compiled C++ loop would reach.  How to read its tables: docs/benchmarks.md.
"""
from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
import time

import numpy as np
from numba import njit

from ..core import Simulation, build_model, load_preset
from ..core.implicit_euler import COARSE_MIN_PARTICLES, COARSE_STIFFNESS_RATIO
from .contact_search import contact_search_rows, format_contact_search
from .scaling_cases import LANDING, SCALING_CASES, same_jelly_values  # noqa: F401 (importers use perf.*)
from .scaling_cases import case_values as _case_values

#: (integrator, dt s, target ms per step) from issue 6
TARGETS = (
    ("explicit-euler", 0.001, 0.25),
    ("midpoint", 0.001, 0.5),
    ("rk4", 0.002, 1.0),
    ("implicit-euler", 1 / 60, 12.0),
    ("implicit-euler", 0.005, 12.0),
)
NEWTON_TARGET_MS = 4.0
FRAME = 1 / 60


@njit(cache=True)
def _fused_euler_plane_step(x, v, force, ends, rest, k, d, inv_mass, gravity, dt, plane_y):
    """The floor: one pass over the springs, one over the particles, plane contact."""
    force[:] = 0.0
    for s in range(ends.shape[0]):
        a = ends[s, 0]
        b = ends[s, 1]
        dx = x[a, 0] - x[b, 0]
        dy = x[a, 1] - x[b, 1]
        dz = x[a, 2] - x[b, 2]
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        inv = 1.0 / length if length > 0.0 else 0.0
        ux, uy, uz = dx * inv, dy * inv, dz * inv
        closing = (v[a, 0] - v[b, 0]) * ux + (v[a, 1] - v[b, 1]) * uy + (v[a, 2] - v[b, 2]) * uz
        mag = -k[s] * (length - rest[s]) - d[s] * closing
        force[a, 0] += mag * ux
        force[a, 1] += mag * uy
        force[a, 2] += mag * uz
        force[b, 0] -= mag * ux
        force[b, 1] -= mag * uy
        force[b, 2] -= mag * uz
    for i in range(x.shape[0]):
        for c in range(3):
            x[i, c] += dt * v[i, c]
            v[i, c] += dt * (force[i, c] * inv_mass[i] + gravity[c])
        if x[i, 1] < plane_y and v[i, 1] < 0.0:
            x[i, 1] = plane_y
            v[i, 1] = -0.8 * v[i, 1]


def _numpy_step(model, x, v, dt):
    """Plain numpy with fancy indexing and np.add.at: the cost a naive port pays."""
    a, b = model.spring_ends[:, 0], model.spring_ends[:, 1]
    d = x[a] - x[b]
    length = np.linalg.norm(d, axis=1)
    u = d / np.maximum(length, 1e-300)[:, None]
    closing = np.einsum("ij,ij->i", v[a] - v[b], u)
    f = (-model.spring_stiffness * (length - model.rest_length) - model.spring_damping * closing)[:, None] * u
    force = np.zeros_like(x)
    np.add.at(force, a, f)
    np.add.at(force, b, -f)
    x = x + dt * v
    v = v + dt * (force / model.mass[:, None] + model.gravity)
    return x, v


def _median_ms(fn, repeats: int, inner: int) -> float:
    fn()  # warm-up (compiles, fills caches)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        times.append((time.perf_counter() - start) / inner)
    return 1e3 * statistics.median(times)


def floor_ms(model, repeats=7):
    x = model.rest_positions.copy()
    v = np.zeros_like(x)
    force = np.zeros_like(x)
    inv_mass = 1.0 / model.mass
    args = (model.spring_ends, model.rest_length, model.spring_stiffness, model.spring_damping,
            inv_mass, np.asarray(model.gravity), 0.001, -1.0)
    fused = _median_ms(lambda: _fused_euler_plane_step(x, v, force, *args), repeats, 200)
    state = [model.rest_positions.copy(), np.zeros_like(x)]

    def numpy_step():
        state[0], state[1] = _numpy_step(model, state[0], state[1], 0.001)

    plain = _median_ms(numpy_step, repeats, 20)
    return fused, plain


def integrator_cost(scene, integrator, dt, duration, repeats):
    """ms per step over a run that includes the fall and the contact (median of repeats).

    Implicit steps vary with contact, so each is timed on its own as well, for the 95th
    percentile and the slowest step (what a live 60 Hz view feels at the impacts).
    """
    model = build_model(scene)
    steps = int(round(duration / dt))
    walls, stats, per_step = [], None, []
    warm = Simulation(model, integrator, dt)
    warm.step(3)  # compile and warm caches
    each = "implicit" in integrator
    for _ in range(repeats):
        sim = Simulation(model, integrator, dt)
        if each:
            times = np.empty(steps)
            for i in range(steps):
                start = time.perf_counter()
                sim.step(1)
                times[i] = time.perf_counter() - start
            walls.append(float(times.sum()))
            per_step.append(times)
        else:
            start = time.perf_counter()
            sim.step(steps)
            walls.append(time.perf_counter() - start)
        stats = sim.stats
    wall = statistics.median(walls)
    row = {"integrator": integrator, "dt": dt, "steps": steps, "ms_per_step": 1e3 * wall / steps,
           "frame_ms": 1e3 * wall / steps * FRAME / dt}
    if "newton_iterations" in stats:
        row["newton_per_step"] = stats["newton_iterations"] / steps
        row["cg_per_step"] = stats["cg_iterations"] / steps
        row["ms_per_newton"] = 1e3 * wall / stats["newton_iterations"]
    if per_step:
        times = per_step[walls.index(wall)] if wall in walls else per_step[-1]
        row["p95_ms"] = 1e3 * float(np.percentile(times, 95))
        row["max_ms"] = 1e3 * float(times.max())
    return row


def _subprocess_json(code: str) -> dict:
    # one thread there too, as in every section but ``threads``
    code = "from softbody_app.core import parallel; parallel.set_default_threads(1)\n" + code
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def startup_seconds() -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "softbody_app", "simulate", "--preset", "plane",
                    "--duration", "0"], check=True, capture_output=True)
    return time.perf_counter() - start


def _scaling_run_code(preset, values_n, duration, measure_compression) -> str:
    """A scaling run for a fresh process: one timed run after a warm-up step, its counts and
    peak memory, and (``measure_compression``) how far its springs are squeezed."""
    return f"""
import json, time
import numpy as np
from softbody_app.core import Simulation, load_preset

def peak_mb():
    # VmHWM is this process's own peak resident set; getrusage's maxrss is inherited
    # from the parent across fork and exec
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float("nan")

sim = Simulation.from_scene(load_preset({preset!r}).with_values({values_n!r}))
sim.integrator.step(sim.state, sim.dt)  # compile (cached kernels load) and warm the caches
sim.reset()
before = dict(sim.stats)
steps = int(round({duration} / sim.dt))
start = time.perf_counter()
sim.step(steps)
wall = time.perf_counter() - start
st = {{key: value - before.get(key, 0) for key, value in sim.stats.items()}}
memory = peak_mb()
compression = float("nan")
if {measure_compression!r}:
    # untimed, the same run again: how far the springs are squeezed, 1 - l / r, its 99th
    # percentile over the springs (the largest alone is one crushed corner spring), largest
    # in the run (working on the springs between timed steps would evict the solver's
    # buffers from the caches: n = 30 read 18-24 % slower)
    sim.reset()
    ends, rest = sim.model.spring_ends, sim.model.rest_length
    compression = 0.0
    for _ in range(steps):
        sim.step(1)
        length = np.linalg.norm(sim.state.x[ends[:, 0]] - sim.state.x[ends[:, 1]], axis=1)
        compression = max(compression, float(np.percentile(1.0 - length / rest, 99)))
print(json.dumps({{"particles": sim.model.num_particles, "springs": sim.model.num_springs,
    "steps": steps, "wall": wall, "newton": st["newton_iterations"], "cg": st["cg_iterations"],
    "unconverged": st["unconverged_steps"], "contact_changes": st["contact_changes"],
    "peak_compression": compression,
    "coarse_steps": st["coarse_level_steps"], "stiffness_ratio": sim.integrator.stiffness_ratio(sim.dt),
    "peak_mb": memory}}))
"""


def implicit_scaling(sizes=(10, 20, 30), cases=tuple(SCALING_CASES), repeats=3, before_pass=None):
    """ms per step, Newton and CG iterations per step of implicit Euler at 1/60 s against the
    lattice size n (1 kg particles and the same springs unless the case scales them), each
    run in its own process so that peak memory is the model's own; also how far its springs
    are squeezed (the 99th percentile of 1 - l / r, largest in the run), a measure of how
    nonlinear its problem is.

    Every case and size runs ``repeats`` times, in as many passes over the whole table, and
    ms per step is the median.  The counts repeat exactly, but on this shared host the
    wall time of the larger bodies, whose buffers live in the shared cache and memory,
    swings with the neighbours' load for minutes at a time (the same jelly at n = 20: 40-105
    ms per step within one hour, n = 10 steady at 3.5-4.1), so repeats back to back would share
    one slow spell; passes spread them over the run.  ``before_pass(k)``, if given, runs
    before pass k (the per-step table's own passes)."""
    runs = {}
    for repeat in range(repeats):
        if before_pass is not None:
            before_pass(repeat)
        for case in cases:
            preset, values, duration = SCALING_CASES[case]
            for n in sizes:
                values_n = {**_case_values(values, n), "body.n": n, "solver.integrator": "implicit-euler",
                            "solver.dt": 1 / 60}
                code = _scaling_run_code(preset, values_n, duration, measure_compression=repeat == 0)
                runs.setdefault((case, n), []).append(_subprocess_json(code))
    rows = []
    for (case, n), results in runs.items():
        first = results[0]
        steps = first["steps"]
        walls = [r["wall"] for r in results]
        wall = float(np.median(walls))
        rows.append({"case": case, "n": n, "particles": first["particles"], "springs": first["springs"],
                     "steps": steps, "ms_per_step": 1e3 * wall / steps,
                     "ms_per_step_range": [1e3 * min(walls) / steps, 1e3 * max(walls) / steps],
                     "newton_per_step": first["newton"] / steps, "cg_per_step": first["cg"] / steps,
                     "contact_changes_per_step": first["contact_changes"] / steps,
                     # the solve is deterministic: a run that counted differently is a finding
                     "counts_repeat": all((r["newton"], r["cg"]) == (first["newton"], first["cg"])
                                          for r in results),
                     "ms_per_newton": 1e3 * wall / max(first["newton"], 1),
                     "ns_per_spring_cg": 1e9 * wall / max(first["cg"], 1) / first["springs"],
                     "unconverged": first["unconverged"], "peak_compression": first["peak_compression"],
                     "coarse_steps": first["coarse_steps"], "stiffness_ratio": first["stiffness_ratio"],
                     "peak_mb": max(r["peak_mb"] for r in results)})
    return rows


def scaling_exponent(rows, case, key="ms_per_step"):
    """p of a least-squares fit rows[key] ~ particles^p over one case's rows."""
    sel = [r for r in rows if r["case"] == case]
    if len(sel) < 2:
        return float("nan")
    logn = np.log([r["particles"] for r in sel])
    logt = np.log([r[key] for r in sel])
    return float(np.polyfit(logn, logt, 1)[0])


def run_perf(quick: bool = False) -> dict:
    import os

    from .machine import machine_info

    try:  # one core; our kernels are single-threaded, so no thread pools to limit
        cpu = sorted(os.sched_getaffinity(0))[0]  # the bench pins to the last one
        os.sched_setaffinity(0, {cpu})
        pinning = f"pinned to CPU {cpu}"
    except (AttributeError, OSError):
        pinning = "not pinned"
    scene = load_preset("plane")
    model = build_model(scene)
    repeats = 3 if quick else 5
    duration = 1.5 if quick else 3.0
    passes = 1 if quick else 3
    samples = []

    def per_step_pass(_pass):
        # the fused loop and every integrator, timed together, once before each scaling pass:
        # a slow spell of the shared host then falls on one pass, not on every sample of a row
        fused, plain = floor_ms(model, repeats=repeats)
        rows = [integrator_cost(scene, integrator, dt, duration, repeats if "implicit" not in integrator else 1)
                for integrator, dt, _target in TARGETS]
        samples.append((fused, plain, rows))

    scaling = implicit_scaling(sizes=(10, 20) if quick else (10, 20, 30), repeats=passes,
                               before_pass=per_step_pass)
    fused = statistics.median(sample[0] for sample in samples)
    plain = statistics.median(sample[1] for sample in samples)
    rows = []
    for i, (_integrator, _dt, target) in enumerate(TARGETS):
        runs = sorted((sample[2][i] for sample in samples), key=lambda row: row["ms_per_step"])
        row = dict(runs[(len(runs) - 1) // 2])  # the median pass's run, its percentiles with it
        row["target_ms"] = target
        row["ms_per_step_range"] = [runs[0]["ms_per_step"], runs[-1]["ms_per_step"]]
        # against the fused loop of its own pass (the issue asks for the ratio in the same run)
        row["fused_ratio"] = statistics.median(sample[2][i]["ms_per_step"] / sample[0] for sample in samples)
        rows.append(row)
    return {"machine": machine_info(), "pinning": pinning, "fused_floor_ms": fused,
            "fused_floor_range": [min(sample[0] for sample in samples), max(sample[0] for sample in samples)],
            "numpy_ms": plain, "rows": rows, "passes": passes, "startup_s": startup_seconds(),
            "scaling": scaling, "scaling_repeats": passes,
            "contact_search": contact_search_rows(sizes=(10, 20) if quick else (10, 20, 30)),
            "duration": duration}


def _counts_note(rows) -> str:
    """Whether the repeated runs counted the same iterations (they should: the solve is
    deterministic)."""
    if len(rows) and all(r.get("counts_repeat", True) for r in rows):
        return "; the iteration counts repeat exactly"
    differing = ", ".join(f"{r['case']} n = {r['n']}" for r in rows if not r.get("counts_repeat", True))
    return f"; iteration counts differed between runs of {differing} (the first run's are shown)"


def _ms_with_range(row, digits=1) -> str:
    """Median ms per step, with the fastest and slowest run where it was timed more than once."""
    low, high = row.get("ms_per_step_range", (row["ms_per_step"],) * 2)
    if high <= low:
        return f"{row['ms_per_step']:.{digits}f}"
    return f"{row['ms_per_step']:.{digits}f} ({low:.{digits}f}-{high:.{digits}f})"


def _passes_text(result) -> str:
    passes = result.get("passes", 1)
    if passes <= 1:
        return "one pass"
    return (f"{passes} passes spread over the bench, one before each scaling pass: each row is the "
            "median pass, the fastest and slowest in brackets, and its ratio to the fused loop is "
            "taken against the loop timed in the same pass")


def format_perf(result: dict) -> str:
    fused = result["fused_floor_ms"]
    lines = ["## Per-step cost (issue 6)", "",
             f"Default plane scene (1000 particles, 12876 springs), contact included, "
             f"{result['duration']:g} s runs from the drop, one core ({result['pinning']}), "
             f"{_passes_text(result)}.", "",
             "| integrator | dt (s) | ms per step | target | x fused loop | ms per 60 Hz frame "
             "| Newton/step | CG/step | ms per Newton |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        ok = "ok" if r["ms_per_step"] <= r["target_ms"] else "MISSED"
        newton = (f"{r['newton_per_step']:.2f} | {r['cg_per_step']:.1f} | {r['ms_per_newton']:.2f}"
                  f" ({'ok' if r['ms_per_newton'] <= NEWTON_TARGET_MS else 'MISSED'} <= 4)"
                  if "newton_per_step" in r else "- | - | -")
        lines.append(f"| {r['integrator']} | {r['dt']:.4g} | {_ms_with_range(r, 3)} | "
                     f"<= {r['target_ms']:g} ({ok}) | {r.get('fused_ratio', r['ms_per_step'] / fused):.1f} | "
                     f"{r['frame_ms']:.2f} | {newton} |")
    slow = [r for r in result["rows"] if "p95_ms" in r]
    if slow:
        lines += ["", "Implicit steps one by one (contact makes them uneven): " + "; ".join(
            f"dt {r['dt']:.4g} s: 95th percentile {r['p95_ms']:.1f} ms, slowest {r['max_ms']:.1f} ms"
            for r in slow) + "."]
    low, high = result.get("fused_floor_range", (fused, fused))
    spread = f" ({low:.3f}-{high:.3f} over the passes)" if high > low else ""
    lines += ["", f"Fused compiled loop (one force pass + Euler + plane contact): {fused:.3f} ms per step{spread}; "
              f"plain numpy with np.add.at: {result['numpy_ms']:.3f} ms per step.", "",
              f"`softbody simulate --preset plane --duration 0`: {result['startup_s']:.2f} s "
              "(installed, numba kernels cached).", "",
              "Implicit Euler at dt = 1/60 s against body size n (1 kg particles and the same springs but in the last case; "
              f"each run in its own process, {result.get('scaling_repeats', 1)} passes over the table: "
              "ms per step is the median, the fastest and slowest run in brackets"
              f"{_counts_note(result['scaling'])}). *spin*: the free preset's spinning cube, 0.5 s, no "
              "contact. *landing*: the plane preset dropped from rest 0.35 m above the plane, 1 s "
              "of impact, bounce and wobble; only n changes, so the body weighs n^3 kg and the "
              "static load on its bottom springs grows in proportion to n. *landing (n g fixed)*: "
              "the same drop under gravity 9.8 x 10 / n m/s^2, which holds that load at the "
              "default cube's while n grows (the impact is gentler too: 2.6 m/s x (10 / n)^1/2). "
              "*landing (same jelly)*: the same drop of the same 4 m, 1000 kg jelly on a finer "
              "lattice: particles of 1000 / n^3 kg, springs and dampers scaled with the spacing "
              "(K = 2000 x 9 / (n - 1) N/m, D = 60 x 9 / (n - 1) N s/m), so that its material and "
              "its strains are the default cube's at every n; its h^2 k / m grows as n^2. "
              "*landing (same jelly), block Jacobi*: the same with the two-level preconditioner "
              "off (`coarse_level = \"off\"`). Compression: the 99th "
              "percentile over the springs of 1 - l / r (l length, r rest length), largest in the "
              "run. Contact changes: the times a step's solve went on because its contact set or "
              "friction changed (a revision, a cone change, a press or a release); in the landings "
              "about one Newton iteration follows each. "
              "h^2 k/m: the step's stiffness against the masses (largest over the particles, "
              f"k summed over a particle's springs); above {COARSE_STIFFNESS_RATIO:g}, on a body of at least "
              f"{COARSE_MIN_PARTICLES} particles, CG's block-Jacobi preconditioner gets the coarse level (`coarse_level = \"auto\"`); two-level steps: the "
              "steps that used it (steps without a Newton iteration need none).", "",
              "| case | n | particles | springs | ms per step | Newton/step | CG/step | CG per Newton "
              "| contact changes/step | ms per Newton | ns per spring per CG iteration "
              "| steps short of the tolerance | compression | h^2 k/m | two-level steps | peak memory (MB) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in result["scaling"]:
        cg_per_newton = s["cg_per_step"] / s["newton_per_step"] if s["newton_per_step"] else float("nan")
        lines.append(f"| {s['case']} | {s['n']} | {s['particles']} | {s['springs']} | "
                     f"{_ms_with_range(s)} | {s['newton_per_step']:.2f} | {s['cg_per_step']:.1f} | "
                     f"{cg_per_newton:.1f} | {s['contact_changes_per_step']:.2f} | "
                     f"{s['ms_per_newton']:.2f} | {s['ns_per_spring_cg']:.1f} | "
                     f"{s['unconverged']} of {s['steps']} | {100 * s['peak_compression']:.0f} % | "
                     f"{s['stiffness_ratio']:.0f} | {s['coarse_steps']} | {s['peak_mb']:.0f} |")
    cases = list(dict.fromkeys(s["case"] for s in result["scaling"]))
    lines += ["", "Fitted ms per step ~ particles^p: " + ", ".join(
        f"{c} p = {scaling_exponent(result['scaling'], c):.2f}" for c in cases) +
        "; ms per Newton iteration ~ particles^p: " + ", ".join(
        f"{c} p = {scaling_exponent(result['scaling'], c, 'ms_per_newton'):.2f}" for c in cases) + ".",
        "", "The same fit of the iteration counts, which do not depend on the host: " + "; ".join(
        f"{c} Newton p = {scaling_exponent(result['scaling'], c, 'newton_per_step'):.2f}, "
        f"CG p = {scaling_exponent(result['scaling'], c, 'cg_per_step'):.2f}" for c in cases) + "."]
    with_contact = [c for c in cases if all(s["contact_changes_per_step"] > 0
                                            for s in result["scaling"] if s["case"] == c)]
    if with_contact:
        lines[-1] = lines[-1][:-1] + "; contact changes per step " + ", ".join(
            f"{c} p = {scaling_exponent(result['scaling'], c, 'contact_changes_per_step'):.2f}"
            for c in with_contact) + "."
    if result.get("contact_search"):
        lines += ["", "How much of the landings' Newton work is finding the contact set: each contact "
                  "step solved again from the same state with the contact set its solve ended with "
                  "given from the start (no revisions, no cone solves; `bench/contact_search.py`). "
                  "Compared only where both solves land on the same step (within 10 x the Newton "
                  "tolerance); where springs buckle E is not convex, and the given set can hold "
                  "another solution of the step (last column).", "",
                  format_contact_search(result["contact_search"]).rstrip()]
    m = result["machine"]
    lines += ["", "Machine: " + ", ".join(f"{k} {v}" for k, v in m.items())]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    quick = "--quick" in (argv if argv is not None else sys.argv[1:])
    from ..core import parallel

    parallel.set_default_threads(1)  # the costs of one thread, as under ``softbody bench``
    print(format_perf(run_perf(quick=quick)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
