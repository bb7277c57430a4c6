"""Our steps against NVIDIA Newton and Warp on the same spring lattice, on the CPU.

``softbody bench --only peers`` (or ``python -m softbody_app.bench.peers``) needs the
``peers`` extra (``pip install '.[peers]'``: warp-lang and newton); without it it prints
one line and returns.  Every engine steps the spring lattice of our ``Model`` (``bench/
peer_lattice.py``): the free preset's spinning cube, no terrain, no gravity.

- Explicit (n = 10, 20, 30, dt = 1 ms, dampers on): our explicit Euler step against
  Newton's ``SolverSemiImplicit`` (float32 symplectic Euler) and a hand-written Warp kernel
  of our explicit Euler in float64.  Positions are checked: the Warp kernel against our
  run, Newton against symplectic Euler on our float64 forces.
- Implicit (n = 10, 20, dt = 1/60 s, undamped): our implicit Euler against Newton's
  ``SolverVBD`` (float32, vertex block descent) at 10 and 50 iterations, and at the
  iteration count that costs what our step costs.  Distance: the largest particle
  distance (m) after ``IMPLICIT_STEPS`` steps from exact backward Euler (ours with
  tight Newton and CG tolerances).

Times are medians of windows of wall time per step, the engines interleaved.  Warp runs
its CPU kernels on one thread; ours run on the threads numba is given (the table's head
says how many).  How to read the table: docs/benchmarks.md.
"""
from __future__ import annotations

import importlib.util
import os
import statistics
import time

import numpy as np

from .machine import load_average
from .peer_engines import NewtonSolver, OurSimulation, WarpEuler, symplectic_euler
from .peer_lattice import free_cube_model, peer_lattice

#: what ``softbody bench --only peers`` prints without the extra (cli/bench_command.py)
SKIP_LINE = "peers: skipped, pip install '.[peers]'"
EXPLICIT_N = (10, 20, 30)
IMPLICIT_N = (10, 20)
EXPLICIT_DT = 1e-3            #: s, our explicit Euler's default step
IMPLICIT_DT = 1 / 60          #: s, one frame
VBD_ITERATIONS = (10, 50)
#: the goal for the threaded kernels: our explicit Euler step at most this share of Newton's
TARGET_OURS_OVER_NEWTON = 0.6
TARGET_N = (20, 30)
CHECK_STEPS = 50              #: explicit steps compared position by position
IMPLICIT_STEPS = 30           #: implicit steps (0.5 s) before the distance is taken
#: exact backward Euler: Newton stops at this velocity correction (m/s), CG at this residual
EXACT_OPTIONS = {"newton_tolerance": 1e-9, "cg_tolerance": 1e-10, "max_newton_iterations": 200}
#: m: float64 kernels summing the same terms in another order; float32 over CHECK_STEPS
WARP_AGREEMENT = 1e-9
NEWTON_AGREEMENT = 1e-4


def missing_extra() -> str | None:
    """The first of warp-lang and newton that is not installed, or None."""
    for module in ("warp", "newton"):
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):  # a module set to None in sys.modules, or a broken one
            found = False
        if not found:
            return module
    return None


def _median_ms(step, steps: int, windows: int) -> float:
    step(2 * max(1, steps // 20))  # warm-up: kernels compiled and loaded, caches filled
    walls = []
    for _ in range(windows):
        start = time.perf_counter()
        step(steps)
        walls.append((time.perf_counter() - start) / steps)
    return 1e3 * statistics.median(walls)


# --- the measurements ------------------------------------------------------------------------

def _distance(a, b) -> float:
    return float(np.linalg.norm(a - b, axis=1).max())


def explicit_row(n: int, steps: int, windows: int) -> dict:
    model = free_cube_model(n, damped=True)
    lattice = peer_lattice(model)
    engines = {"ours": OurSimulation(model, "explicit-euler", EXPLICIT_DT),
               "newton": NewtonSolver(lattice, EXPLICIT_DT, "semi-implicit"),
               "warp": WarpEuler(lattice, EXPLICIT_DT)}
    for engine in engines.values():  # positions after CHECK_STEPS from the same start
        engine.step(CHECK_STEPS)
    warp_error = _distance(engines["warp"].positions(), engines["ours"].positions())
    newton_error = _distance(engines["newton"].positions(), symplectic_euler(model, CHECK_STEPS, EXPLICIT_DT))
    ms = {}
    # interleaved windows: a spell of load on the shared host falls on every engine alike
    for _ in range(windows):
        for name, engine in engines.items():
            ms.setdefault(name, []).append(_median_ms(engine.step, steps, 1))
    ms = {name: statistics.median(values) for name, values in ms.items()}
    return {"n": n, "particles": model.num_particles, "springs": model.num_springs,
            "ours_ms": ms["ours"], "newton_ms": ms["newton"], "warp_ms": ms["warp"],
            "newton_ratio": ms["newton"] / ms["ours"], "warp_ratio": ms["warp"] / ms["ours"],
            "warp_error_m": warp_error, "newton_error_m": newton_error,
            "launch": engines["newton"].launch_mode}


def _timed_run(engine, steps: int) -> tuple[float, np.ndarray]:
    """ms per step over ``steps`` steps from the initial state, and the final positions."""
    start = time.perf_counter()
    engine.step(steps)
    return 1e3 * (time.perf_counter() - start) / steps, engine.positions()


def _equal_time_vbd(lattice, ms: dict, trials: int = 12):
    """The most VBD iterations whose step, measured, costs at most ours (at least one):
    (iterations, ms per step, final positions).  Starts where VBD's cost, affine in its
    iterations, meets ours between the two timed counts, and walks up or down from there."""
    lo, hi = VBD_ITERATIONS
    per_iteration = (ms[f"vbd{hi}"] - ms[f"vbd{lo}"]) / (hi - lo)
    fixed = ms[f"vbd{lo}"] - lo * per_iteration
    guess = max(1, round((ms["ours"] - fixed) / per_iteration)) if per_iteration > 0 else 1
    measured = {}

    def run(it):
        if it not in measured:
            measured[it] = _timed_run(NewtonSolver(lattice, IMPLICIT_DT, "vbd", it), IMPLICIT_STEPS)
        return measured[it][0] <= ms["ours"]

    it = guess
    if run(it):
        while len(measured) < trials and run(it + 1):
            it += 1
    else:
        while it > 1 and len(measured) < trials and not run(it - 1):
            it -= 1
        it = max(1, it - 1)
        run(it)
    return (it, *measured[it])


def implicit_row(n: int, windows: int) -> dict:
    model = free_cube_model(n)
    lattice = peer_lattice(model)
    exact = OurSimulation(model, "implicit-euler", IMPLICIT_DT, **EXACT_OPTIONS)
    exact.step(IMPLICIT_STEPS)
    reference = exact.positions()
    # warm-up runs compile and load the kernels; each timed run starts from the initial state
    OurSimulation(model, "implicit-euler", IMPLICIT_DT).step(2)
    NewtonSolver(lattice, IMPLICIT_DT, "vbd", 1)
    runs = {"ours": lambda: OurSimulation(model, "implicit-euler", IMPLICIT_DT)}
    for it in VBD_ITERATIONS:
        runs[f"vbd{it}"] = lambda it=it: NewtonSolver(lattice, IMPLICIT_DT, "vbd", it)
    ms, error = {}, {}
    for _ in range(windows):
        for name, make in runs.items():
            t, x = _timed_run(make(), IMPLICIT_STEPS)
            ms.setdefault(name, []).append(t)
            error[name] = _distance(x, reference)
    ms = {name: statistics.median(values) for name, values in ms.items()}
    equal, t, x = _equal_time_vbd(lattice, ms)
    row = {"n": n, "particles": model.num_particles, "springs": model.num_springs,
           "ours_ms": ms["ours"], "ours_error_m": error["ours"],
           "equal_time_iterations": equal, "equal_time_ms": t, "equal_time_error_m": _distance(x, reference)}
    for it in VBD_ITERATIONS:
        row[f"vbd{it}_ms"] = ms[f"vbd{it}"]
        row[f"vbd{it}_ratio"] = ms[f"vbd{it}"] / ms["ours"]
        row[f"vbd{it}_error_m"] = error[f"vbd{it}"]
    return row


def run_peers(quick: bool = False) -> dict | None:
    """Explicit and implicit rows, or None when the extra is not installed."""
    if missing_extra():
        return None
    import newton
    import warp as wp

    wp.config.log_level = wp.LOG_ERROR  # no start-up banner or compile lines in the table
    wp.init()
    import numba

    steps, windows = (100, 3) if quick else (400, 5)
    explicit_n = EXPLICIT_N[:2] if quick else EXPLICIT_N
    results = {"warp": wp.__version__, "newton": newton.__version__, "cores": os.cpu_count(),
               "numba_threads": numba.get_num_threads(), "load_start": load_average(),
               "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    results["explicit"] = [explicit_row(n, steps, windows) for n in explicit_n]
    results["implicit"] = [implicit_row(n, 1 if quick else 3) for n in IMPLICIT_N]
    results["load_end"] = load_average()
    return results


def format_peers(results) -> str:
    if results is None:
        return SKIP_LINE
    e, i = results["explicit"], results["implicit"]
    lines = [f"# Peers: Newton {results['newton']} and Warp {results['warp']} on our lattice, CPU", "",
             f"{results['date']}, {results['cores']} cores, numba threads {results['numba_threads']}, "
             f"load average (1, 5, 15 min) {results['load_start']} at start, {results['load_end']} "
             "at end. Warp's CPU kernels run on one thread; Newton and the Warp kernel are "
             + ("launched as captured Warp graphs (no Python between kernels)."
                if all(r["launch"] == "graph" for r in e) else "launched kernel by kernel "
                "(this Warp cannot capture CPU graphs)."), "",
             "Free preset's spinning cube, no terrain. Time ÷ ours: peer ms per step over ours "
             "(below 1: the peer is faster).", "",
             f"## Explicit, dt = {EXPLICIT_DT * 1e3:g} ms", "",
             "| n | particles | springs | ours (ms) | Newton SemiImplicit f32 (ms) | ÷ ours | "
             "Warp kernel f64 (ms) | ÷ ours | Warp vs ours (m) | Newton vs symplectic Euler (m) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in e:
        warp_ok = "" if r["warp_error_m"] <= WARP_AGREEMENT else " (DIFFERS)"
        newton_ok = "" if r["newton_error_m"] <= NEWTON_AGREEMENT else " (DIFFERS)"
        lines.append(f"| {r['n']} | {r['particles']} | {r['springs']} | {r['ours_ms']:.3f} | "
                     f"{r['newton_ms']:.3f} | {r['newton_ratio']:.2f} | {r['warp_ms']:.3f} | "
                     f"{r['warp_ratio']:.2f} | {r['warp_error_m']:.1e}{warp_ok} | "
                     f"{r['newton_error_m']:.1e}{newton_ok} |")
    target = [r for r in e if r["n"] in TARGET_N]
    if target:
        ours_over_newton = ", ".join(f"{1 / r['newton_ratio']:.2f} (n = {r['n']})" for r in target)
        met = all(1 / r["newton_ratio"] <= TARGET_OURS_OVER_NEWTON for r in target)
        lines += ["", f"Target: our step at most {TARGET_OURS_OVER_NEWTON:g} × Newton's at n = "
                  f"{' and '.join(str(n) for n in TARGET_N)}; ours ÷ Newton = {ours_over_newton}: "
                  f"{'met' if met else 'not met'}."]
    lines += ["", f"Positions after {CHECK_STEPS} steps, largest particle distance; agreement "
              f"means at most {WARP_AGREEMENT:g} m (float64) and {NEWTON_AGREEMENT:g} m (float32).", "",
              f"## Implicit, dt = 1/60 s, {IMPLICIT_STEPS} steps, undamped", "",
              "| n | ours (ms) | ours from exact (m) | " +
              " | ".join(f"VBD {it} it. (ms) | ÷ ours | from exact (m)" for it in VBD_ITERATIONS) +
              " | VBD at equal time: iterations | ÷ ours | from exact (m) |",
              "|---|---|---|" + "---|---|---|" * len(VBD_ITERATIONS) + "---|---|---|"]
    for r in i:
        cells = " | ".join(f"{r[f'vbd{it}_ms']:.2f} | {r[f'vbd{it}_ratio']:.1f} | {r[f'vbd{it}_error_m']:.1e}"
                           for it in VBD_ITERATIONS)
        lines.append(f"| {r['n']} | {r['ours_ms']:.2f} | {r['ours_error_m']:.1e} | {cells} | "
                     f"{r['equal_time_iterations']} | {r['equal_time_ms'] / r['ours_ms']:.2f} | "
                     f"{r['equal_time_error_m']:.1e} |")
    lines += ["", "From exact: largest particle distance from backward Euler solved to a Newton "
              f"tolerance of {EXACT_OPTIONS['newton_tolerance']:g} m/s (ours, default tolerances "
              "otherwise)."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import sys

    print(format_peers(run_peers(quick="--quick" in sys.argv)), end="")
