"""Per-step cost on one thread against every thread (``core.parallel``), and where threads pay.

``python -m softbody_app.bench.threads`` (or ``softbody bench --only threads``) prints, for a
cube of n = 10, 20, 30 particles per edge dropped on the plane, the wall ms per step with one
thread and with all (explicit Euler at 1 ms, RK4 at 2 ms, implicit Euler at 1/60 s) and the
speedup, and a small-scene table (explicit Euler, threads forced on below the threshold) from
which ``parallel.SMALL_SCENE_PARTICLES`` was chosen.  The two settings step the same run in
turn, a few steps each, and the medians are compared, so a load that comes and goes on a shared
host falls on both alike.  The speedup is of wall time (threads spend more CPU to take less
wall); the process CPU time per step is printed beside it, since on a loaded host it still
shows the extra work the threaded kernels do, which the wall time buries under waits, and so is
the calling thread's CPU time, the step's critical path (``time_in_turn``): one thread's CPU
time over it estimates the speedup on free cores.
"""
from __future__ import annotations

import math
import os
import statistics
import time

import numpy as np
from numba import njit, prange

from ..core import Simulation, load_preset, parallel

#: (integrator, dt s)
INTEGRATORS = (("explicit-euler", 0.001), ("rk4", 0.002), ("implicit-euler", 1 / 60))
#: done-when targets at n = 30, all threads against one, on a 2-core host
TARGETS = {"explicit-euler": 1.7, "rk4": 1.7, "implicit-euler": 1.5}
SIZES = (10, 20, 30)
SMALL_SIZES = (6, 8, 10, 11, 12, 14)


def _scene(n: int, integrator: str, dt: float):
    # the jelly starts 5 cm above the plane (y = -1 m) at 2 m/s: it lands in the warm-up
    # round, so the timed steps include contact (and implicit Euler's Newton iterations)
    return load_preset("plane").with_values({
        "body.n": n, "body.rotation": 0.0, "body.center": [0.0, 1.05, 0.0], "body.velocity": [0.0, -2.0, 0.0],
        "solver.integrator": integrator, "solver.dt": dt})


def time_in_turn(sim, settings, steps: int, rounds: int) -> tuple:
    """Median wall ms, process CPU ms (every thread's) and calling-thread CPU ms per step of
    ``sim`` under each thread count in ``settings``, three dicts, taking ``steps`` steps with
    each in turn for ``rounds`` rounds (after one warm-up round).

    The calling thread runs the serial parts and its share of every threaded pass, and a
    thread waiting at a barrier sleeps (``OMP_WAIT_POLICY=PASSIVE``), so its CPU time is the
    step's critical path without the waits for a core: one thread's CPU time over it
    estimates the speedup on free cores even where the host is loaded (barrier wake-ups and
    shared memory bandwidth left out)."""
    wall = {k: [] for k in settings}
    cpu = {k: [] for k in settings}
    path = {k: [] for k in settings}
    for round_ in range(rounds + 1):
        for k in settings:
            sim.threads = k
            start, used, own = time.perf_counter(), time.process_time(), time.thread_time()
            sim.step(steps)
            if round_:
                wall[k].append(1e3 * (time.perf_counter() - start) / steps)
                cpu[k].append(1e3 * (time.process_time() - used) / steps)
                path[k].append(1e3 * (time.thread_time() - own) / steps)
    return tuple({k: statistics.median(v) for k, v in samples.items()} for samples in (wall, cpu, path))


def _on_every_core() -> None:
    """Undo the bench's pinning to one core (``machine.pin_to_one_core``): threads need cores."""
    try:
        os.sched_setaffinity(0, range(os.cpu_count() or 1))
    except (AttributeError, OSError):  # not Linux, or CPUs outside this process's set
        pass


def run_threads(quick: bool = False, threads: int | None = None) -> dict:
    """The rows of both tables; ``threads``: the 'all' setting (default every core)."""
    _on_every_core()
    every = threads or parallel.available_threads()
    rows = []
    for n in SIZES[:2] if quick else SIZES:
        for integrator, dt in INTEGRATORS:
            sim = Simulation.from_scene(_scene(n, integrator, dt))
            per_step = 2 if integrator == "implicit-euler" else (20 if n <= 20 else 5)
            ms, cpu, path = time_in_turn(sim, (1, every), per_step, 3 if quick else 7)
            rows.append({"n": n, "particles": sim.model.num_particles, "integrator": integrator,
                         "dt": dt, "one": ms[1], "all": ms[every], "speedup": ms[1] / ms[every],
                         "cpu_one": cpu[1], "cpu_all": cpu[every], "path_all": path[every],
                         "path_speedup": cpu[1] / path[every],
                         "threads": parallel.threads_for(sim.model.num_particles, every)})
    small = []
    threshold = parallel.SMALL_SCENE_PARTICLES
    try:
        parallel.SMALL_SCENE_PARTICLES = 0  # threads forced on, to see where they start to pay
        for n in SMALL_SIZES[::2] if quick else SMALL_SIZES:
            sim = Simulation.from_scene(_scene(n, "explicit-euler", 0.001))
            ms = time_in_turn(sim, (1, every), 50, 3 if quick else 9)[0]
            small.append({"n": n, "particles": sim.model.num_particles, "one": ms[1], "all": ms[every],
                          "speedup": ms[1] / ms[every]})
    finally:
        parallel.SMALL_SCENE_PARTICLES = threshold
    return {"rows": rows, "small": small, "threads": every, "threshold": threshold,
            "cores": parallel.available_threads(), "kernel": kernel_rows(20 if quick else 30, every),
            "host": host_check(every)}


@njit(parallel=True, nogil=True, cache=True)
def _busy_sum(values):
    count = (values.shape[0] + parallel.CHUNK - 1) // parallel.CHUNK
    partial = np.empty(count)
    for c in prange(count):
        total = 0.0
        for i in range(c * parallel.CHUNK, min(values.shape[0], c * parallel.CHUNK + parallel.CHUNK)):
            total += math.sin(values[i])
        partial[c] = total
    return partial.sum()


def host_check(every: int, repeats: int = 5) -> dict:
    """Wall and process CPU seconds of an embarrassingly parallel kernel (no memory traffic
    to speak of) on one thread and on ``every``: whether this host lets threads pay at all;
    and the calling thread's CPU estimate of its speedup (``time_in_turn``), which should be
    about ``every`` whatever the load."""
    import numba

    values = np.linspace(0.0, 1.0, 4_000_000)
    _busy_sum(values)
    out = {}
    for count in (1, every, 1, every):
        numba.set_num_threads(count)
        wall, cpu, own = time.perf_counter(), time.process_time(), time.thread_time()
        for _ in range(repeats):
            _busy_sum(values)
        out.setdefault(count, []).append((time.perf_counter() - wall, time.process_time() - cpu,
                                          time.thread_time() - own))
    numba.set_num_threads(parallel.available_threads())
    best = {k: min(v) for k, v in out.items()}
    return {"one_wall": best[1][0], "one_cpu": best[1][1], "all_wall": best[every][0],
            "all_cpu": best[every][1], "speedup": best[1][0] / best[every][0],
            "estimate": best[1][1] / best[every][2]}


def kernel_rows(n: int, every: int, repeats: int = 15) -> list:
    """Median and fastest wall ms and median CPU ms (the process's, every thread's) of one
    spring-force evaluation and one Hessian product at ``n`` (a slightly deformed state): the
    serial scatter, the blocked kernel (``SpringBlocks``) and the per-spring buffer then gather
    (``gather_kernels``) on one thread and on ``every``, and the blocked kernel's ``every``-block
    plan run by one thread (its total work), interleaved.  On a loaded host the CPU time of a
    one-thread kernel is its cost without the time it waited for a core."""
    import numba

    from ..core.model import build_model
    from ..core.pcg import hessian_product, hessian_product_blocked
    from ..core.spring_forces import add_spring_forces, spring_forces_blocked
    from .gather_kernels import Incidence, hessian_product_gathered, spring_forces_gathered

    model = build_model(_scene(n, "explicit-euler", 0.001))
    rng = np.random.default_rng(0)
    x = model.rest_positions + 0.01 * model.size / n * rng.standard_normal(model.rest_positions.shape)
    v = rng.standard_normal(x.shape)
    blocks = rng.standard_normal((model.num_springs, 6))
    ends = model.spring_ends
    adj = Incidence(ends, model.num_particles)
    one = parallel.SpringBlocks(ends, model.num_particles, 1)
    cut = parallel.SpringBlocks(ends, model.num_particles, every)
    coefficients = (ends, model.rest_length, model.spring_stiffness, model.spring_damping)
    out = np.zeros_like(x)

    def forces_serial():
        out[:] = 0.0
        add_spring_forces(x, v, *coefficients, out)

    kernels = {
        ("spring forces", "serial scatter"): (forces_serial, 1),
        ("spring forces", "blocked, 1 thread"):
            (lambda: spring_forces_blocked(x, v, *coefficients, *one.arrays(), out), 1),
        ("spring forces", f"blocked, {cut.count} blocks on 1 thread"):
            (lambda: spring_forces_blocked(x, v, *coefficients, *cut.arrays(), out), 1),
        ("spring forces", f"blocked, {every} threads"):
            (lambda: spring_forces_blocked(x, v, *coefficients, *cut.arrays(), out), every),
        ("spring forces", "buffer + gather, 1 thread"):
            (lambda: spring_forces_gathered(x, v, *coefficients, *adj.arrays(), out), 1),
        ("spring forces", f"buffer + gather, {every} threads"):
            (lambda: spring_forces_gathered(x, v, *coefficients, *adj.arrays(), out), every),
        ("Hessian product", "serial scatter"): (lambda: hessian_product(ends, blocks, model.mass, v, out), 1),
        ("Hessian product", "blocked, 1 thread"):
            (lambda: hessian_product_blocked(ends, blocks, model.mass, v, out, *one.arrays()), 1),
        ("Hessian product", f"blocked, {cut.count} blocks on 1 thread"):
            (lambda: hessian_product_blocked(ends, blocks, model.mass, v, out, *cut.arrays()), 1),
        ("Hessian product", f"blocked, {every} threads"):
            (lambda: hessian_product_blocked(ends, blocks, model.mass, v, out, *cut.arrays()), every),
        ("Hessian product", "buffer + gather, 1 thread"):
            (lambda: hessian_product_gathered(ends, blocks, model.mass, v, out, *adj.arrays()), 1),
        ("Hessian product", f"buffer + gather, {every} threads"):
            (lambda: hessian_product_gathered(ends, blocks, model.mass, v, out, *adj.arrays()), every),
    }
    samples = {key: [] for key in kernels}
    cpu = {key: [] for key in kernels}
    for round_ in range(repeats + 1):
        for key, (kernel, count) in kernels.items():
            numba.set_num_threads(count)
            start, used = time.perf_counter(), time.process_time()
            kernel()
            if round_:
                samples[key].append(1e3 * (time.perf_counter() - start))
                cpu[key].append(1e3 * (time.process_time() - used))
    numba.set_num_threads(parallel.available_threads())
    parallel.use_threads(1)
    rows = []
    for (pass_, kernel), values in samples.items():
        serial = statistics.median(cpu[(pass_, "serial scatter")])
        rows.append({"n": n, "springs": model.num_springs, "pass": pass_, "kernel": kernel,
                     "ms": statistics.median(values), "fastest": min(values),
                     "cpu": statistics.median(cpu[(pass_, kernel)]),
                     "cpu_of_serial": statistics.median(cpu[(pass_, kernel)]) / serial})
    return rows


def _step_parts(sim, parts: dict, threads: int, warm: int, steps: int, clock) -> dict:
    """``clock`` ms per step of each part (``{name: (module, function) or a list of them}``,
    timed by wrapping those functions) and of the rest, over ``steps`` steps after ``warm``."""
    used = {name: 0.0 for name in parts}
    originals = []

    def timed(owner, attribute, name):
        original = getattr(owner, attribute)
        originals.append((owner, attribute, original))

        def wrapper(*args, **kwargs):
            start = clock()
            try:
                return original(*args, **kwargs)
            finally:
                used[name] += clock() - start
        setattr(owner, attribute, wrapper)

    sim.threads = threads
    sim.step(warm)  # lands on the plane: the timed steps are in contact
    try:
        for name, where in parts.items():
            for owner, attribute in where if isinstance(where, list) else [where]:
                timed(owner, attribute, name)
        start = clock()
        sim.step(steps)
        total = clock() - start
    finally:
        for owner, attribute, original in originals:
            setattr(owner, attribute, original)
        parallel.use_threads(1)
    out = {name: 1e3 * value / steps for name, value in used.items()}
    out["rest"] = 1e3 * (total - sum(used.values())) / steps
    out["step"] = 1e3 * total / steps
    return out


def explicit_step_parts(n: int = 30, threads: int = 1, steps: int = 200) -> dict:
    """Process CPU ms per explicit Euler step of each of its parts at ``n`` on ``threads``:
    the force and acceleration pass, the stage sums, collider contact and the rest (what no
    thread shares), timed by wrapping those functions around ``steps`` steps in contact."""
    from ..core import explicit

    parts = {"forces and accelerations": (explicit, "internal_accelerations"), "axpy": (parallel, "axpy"),
             "collider contact": [(explicit, "constrain_accelerations"), (explicit, "resolve_contacts")]}
    sim = Simulation.from_scene(_scene(n, "explicit-euler", 0.001))
    return _step_parts(sim, parts, threads, 20, steps, time.process_time)


def implicit_step_parts(n: int = 30, threads: int = 1, steps: int = 6) -> dict:
    """The calling thread's CPU ms per implicit Euler step (1/60 s) of each of its parts at
    ``n`` on ``threads``: the CG solves, the Hessian blocks, E with its gradient, E alone (the
    line search) and the rest.  On two threads that thread's time is the critical path
    (``time_in_turn``), so a part's ratio to its one-thread time is its estimated speedup."""
    from ..core import implicit_euler, pcg

    parts = {"CG solves": (pcg.FilteredPCG, "solve"), "Hessian blocks": (implicit_euler, "spring_hessian_blocks"),
             "E and gradient": (implicit_euler, "potential_and_gradient"), "E": (implicit_euler, "potential")}
    sim = Simulation.from_scene(_scene(n, "implicit-euler", 1 / 60))
    return _step_parts(sim, parts, threads, 2, steps, time.thread_time)


def cg_costs(n: int = 30, threads: int = 1, repeats: int = 9) -> dict:
    """The calling thread's CPU ms of one CG iteration and of a solve's set-up at ``n`` on
    ``threads``: ``filtered_pcg`` from zero with 1 and with 21 iterations (its tolerance out of
    reach) on the clamped Hessian of a slightly deformed state, medians of ``repeats``."""
    from ..core import implicit_terms
    from ..core.model import build_model
    from ..core.pcg import FilteredPCG

    model = build_model(_scene(n, "implicit-euler", 1 / 60))
    rng = np.random.default_rng(0)
    count = model.num_particles
    x = model.rest_positions + 0.01 * model.size / n * rng.standard_normal((count, 3))
    ends = model.spring_ends
    u0 = np.empty((model.num_springs, 3))
    implicit_terms.spring_directions(model.rest_positions, ends, u0)
    blocks, diagonal = np.empty((model.num_springs, 6)), np.empty((count, 6))
    implicit_terms.spring_hessian_blocks(x, model.mass, ends, model.rest_length, model.spring_stiffness,
                                         model.spring_damping, u0, 1 / 60, True, blocks, diagonal)
    b = rng.standard_normal((count, 3)) * model.mass[:, None]
    free, normal = np.zeros(count, dtype=np.int8), np.zeros((count, 3))
    solver = FilteredPCG(model)
    ms = {}
    parallel.use_threads(threads)
    try:
        for iterations in (1, 21):
            samples = []
            for round_ in range(repeats + 1):
                start = time.thread_time()
                solver.solve(blocks, diagonal, b, np.zeros((count, 3)), free, normal, 1e-30, 0.0, iterations)
                if round_:
                    samples.append(1e3 * (time.thread_time() - start))
            ms[iterations] = statistics.median(samples)
    finally:
        parallel.use_threads(1)
    iteration = (ms[21] - ms[1]) / 20
    return {"iteration": iteration, "set_up": ms[1] - iteration}


def format_threads(result: dict) -> str:
    every = result["threads"]
    lines = [f"## Threads: ms per step on 1 thread and on {every} (numba's pool: {result['cores']})", "",
             f"| n | particles | integrator, dt | 1 thread ms | {every} threads ms | speedup | target (n = 30) "
             f"| CPU ms, 1 / {every} threads | calling thread's CPU ms, {every} threads | estimate on free cores |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        target = TARGETS[r["integrator"]] if r["n"] == 30 else None
        note = "" if r["threads"] == every else f" (ran on {r['threads']}: below the threshold)"
        mark = "" if target is None else f">= {target:g}x {'met' if r['speedup'] >= target else 'NOT met'}"
        lines.append(f"| {r['n']} | {r['particles']} | {r['integrator']}, {r['dt']:.4g} s | {r['one']:.3f} | "
                     f"{r['all']:.3f}{note} | {r['speedup']:.2f}x | {mark} | {r['cpu_one']:.3f} / {r['cpu_all']:.3f} | "
                     f"{r['path_all']:.3f} | {r['path_speedup']:.2f}x |")
    lines += ["", f"Small scenes, explicit Euler at 1 ms with threads forced on (below "
              f"{result['threshold']} particles a step stays on one thread):", "",
              f"| n | particles | 1 thread ms | {every} threads ms | speedup |", "|---|---|---|---|---|"]
    for r in result["small"]:
        lines.append(f"| {r['n']} | {r['particles']} | {r['one']:.3f} | {r['all']:.3f} | {r['speedup']:.2f}x |")
    h = result["host"]
    lines += ["", f"Host check, an embarrassingly parallel kernel: 1 thread {h['one_wall']:.2f} s wall "
              f"({h['one_cpu']:.2f} s CPU), {every} threads {h['all_wall']:.2f} s wall ({h['all_cpu']:.2f} s CPU): "
              f"{h['speedup']:.2f}x. Below about {0.8 * every:.1f}x the host is not giving this process "
              f"{every} free cores, and the tables' wall times cannot show what threads save. The "
              f"calling thread's CPU time gives this kernel {h['estimate']:.2f}x on free cores (it should "
              f"read about {every}x: the check of the tables' estimate column)."]
    lines += ["", "One spring-force evaluation and one Hessian product (a slightly deformed state), the "
              "kernels alone, interleaved:", "",
              "| n | springs | pass | kernel | wall ms, median | wall ms, fastest | CPU ms, median | CPU / serial's |",
              "|---|---|---|---|---|---|---|---|"]
    for r in result["kernel"]:
        lines.append(f"| {r['n']} | {r['springs']} | {r['pass']} | {r['kernel']} | {r['ms']:.3f} | "
                     f"{r['fastest']:.3f} | {r['cpu']:.3f} | {r['cpu_of_serial']:.2f} |")
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    lines += ["", f"Load average at the end: {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} (1 / 5 / 15 min)."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    print(format_threads(run_threads(quick=args.quick, threads=args.threads)))
