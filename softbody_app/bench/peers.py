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

from ..core import Simulation
from ..core.spring_forces import internal_forces
from .machine import load_average
from .peer_lattice import free_cube_model, peer_lattice, spring_coloring

#: what ``softbody bench --only peers`` prints without the extra (cli/bench_command.py)
SKIP_LINE = "peers: skipped, pip install '.[peers]'"
EXPLICIT_N = (10, 20, 30)
IMPLICIT_N = (10, 20)
EXPLICIT_DT = 1e-3            #: s, our explicit Euler's default step
IMPLICIT_DT = 1 / 60          #: s, one frame
VBD_ITERATIONS = (10, 50)
#: issue 32: with all threads, our explicit Euler step at most this share of Newton's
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


# --- the engines -----------------------------------------------------------------------------

class _Ours:
    def __init__(self, model, integrator, dt, **options):
        self.sim = Simulation(model, integrator, dt, **options)

    def step(self, steps):
        self.sim.step(steps)

    def positions(self):
        return self.sim.state.x.copy()


def _newton_model(lattice, colored: bool):
    import newton
    import warp as wp

    builder = newton.ModelBuilder(up_axis=newton.Axis.Y, gravity=tuple(lattice.gravity))
    # radius 0: no particle-particle contact, which our lattice does not have either
    builder.add_particles([tuple(p) for p in lattice.positions], [tuple(v) for v in lattice.velocities],
                          lattice.mass.tolist(), radius=[0.0] * lattice.num_particles)
    for (a, b), k, d in zip(lattice.ends, lattice.stiffness, lattice.damping):
        builder.add_spring(int(a), int(b), float(k), float(d), 0.0)
    if colored:
        builder.particle_color_groups = spring_coloring(lattice.num_particles, lattice.ends)
    model = builder.finalize(device="cpu")
    # our rest lengths, not the builder's float32 recomputation from the positions
    model.spring_rest_length.assign(wp.array(lattice.rest_length.astype(np.float32), device="cpu"))
    model.particle_grid = None
    return model


def _captured(wp, body):
    """A Warp graph of ``body()`` replayed by the returned callable (launches without Python
    in between, as a CUDA graph does on the GPU), or ``body`` itself where capture fails."""
    try:
        with wp.ScopedCapture(device="cpu") as capture:
            body()
    except Exception:  # an older Warp without CPU capture: plain launches, still correct
        return body, "launches"
    return (lambda: wp.capture_launch(capture.graph)), "graph"


class _NewtonSolver:
    """One Newton solver on our lattice: two ping-pong states, stepped two at a time."""

    def __init__(self, lattice, dt, solver: str, iterations: int = 10):
        import newton
        import warp as wp

        self.wp = wp
        colored = solver == "vbd"
        self.model = _newton_model(lattice, colored)
        if colored:
            self.solver = newton.solvers.SolverVBD(self.model, iterations=iterations)
        else:
            self.solver = newton.solvers.SolverSemiImplicit(self.model)
        self.a, self.b = self.model.state(), self.model.state()
        self.dt = dt
        self._pair()  # first steps outside the graph: kernels load, buffers settle
        self.replay, self.launch_mode = _captured(wp, self._pair)
        self.reset()

    def _pair(self):
        self.solver.step(self.a, self.b, None, None, self.dt)
        self.solver.step(self.b, self.a, None, None, self.dt)

    def reset(self):
        """Back to the model's initial positions and velocities."""
        self.wp.copy(self.a.particle_q, self.model.particle_q)
        self.wp.copy(self.a.particle_qd, self.model.particle_qd)

    def step(self, steps):
        if steps % 2:
            raise ValueError("Newton's states alternate: step an even number of times")
        for _ in range(steps // 2):
            self.replay()
        self.wp.synchronize()

    def positions(self):
        return self.a.particle_q.numpy().astype(np.float64)


def _warp_kernels():
    import warp as wp

    @wp.kernel
    def spring_forces(x: wp.array(dtype=wp.vec3d), v: wp.array(dtype=wp.vec3d),
                      ends: wp.array(dtype=wp.int32), rest: wp.array(dtype=wp.float64),
                      stiffness: wp.array(dtype=wp.float64), damping: wp.array(dtype=wp.float64),
                      force: wp.array(dtype=wp.vec3d)):
        s = wp.tid()
        a = ends[2 * s]
        b = ends[2 * s + 1]
        d = x[a] - x[b]
        length = wp.length(d)
        inv = wp.float64(0.0)
        if length > wp.float64(0.0):
            inv = wp.float64(1.0) / length
        u = d * inv
        closing = wp.dot(v[a] - v[b], u)
        f = u * (-stiffness[s] * (length - rest[s]) - damping[s] * closing)
        wp.atomic_add(force, a, f)
        wp.atomic_sub(force, b, f)

    @wp.kernel
    def euler_update(x: wp.array(dtype=wp.vec3d), v: wp.array(dtype=wp.vec3d),
                     force: wp.array(dtype=wp.vec3d), inv_mass: wp.array(dtype=wp.float64),
                     gravity: wp.vec3d, dt: wp.float64):
        i = wp.tid()
        a = force[i] * inv_mass[i] + gravity
        x[i] = x[i] + v[i] * dt
        v[i] = v[i] + a * dt

    return spring_forces, euler_update


class _WarpEuler:
    """Our explicit Euler as two Warp kernels in float64: scatter the springs, update."""

    def __init__(self, lattice, dt):
        import warp as wp

        self.wp = wp
        self.forces_kernel, self.update_kernel = _warp_kernels()
        arr = lambda a, t: wp.array(a, dtype=t, device="cpu")  # noqa: E731
        self.x = arr(lattice.positions, wp.vec3d)
        self.v = arr(lattice.velocities, wp.vec3d)
        self.force = wp.zeros(lattice.num_particles, dtype=wp.vec3d, device="cpu")
        self.spring_args = [arr(lattice.spring_indices, wp.int32), arr(lattice.rest_length, wp.float64),
                            arr(lattice.stiffness, wp.float64), arr(lattice.damping, wp.float64)]
        self.inv_mass = arr(1.0 / lattice.mass, wp.float64)
        self.gravity = wp.vec3d(*lattice.gravity)
        self.dt = wp.float64(dt)
        self.springs, self.particles = lattice.num_springs, lattice.num_particles

        self.x0, self.v0 = self.x.numpy(), self.v.numpy()
        self.replay, self.launch_mode = _captured(wp, self._step)
        self.reset()

    def _step(self):
        wp = self.wp
        self.force.zero_()
        wp.launch(self.forces_kernel, dim=self.springs, device="cpu",
                  inputs=[self.x, self.v, *self.spring_args, self.force])
        wp.launch(self.update_kernel, dim=self.particles, device="cpu",
                  inputs=[self.x, self.v, self.force, self.inv_mass, self.gravity, self.dt])

    def reset(self):
        self.x.assign(self.x0)
        self.v.assign(self.v0)

    def step(self, steps):
        for _ in range(steps):
            self.replay()
        self.wp.synchronize()

    def positions(self):
        return self.x.numpy().astype(np.float64)


def symplectic_euler(model, steps: int, dt: float, state=None) -> np.ndarray:
    """Positions after ``steps`` of v1 = v0 + h a(x0, v0), x1 = x0 + h v1 on our float64 forces
    (Newton's SolverSemiImplicit's scheme) from ``state`` (default: the initial state), for
    checking Newton's lattice against ours."""
    state = model.initial_state() if state is None else state
    x, v = state.x, state.v
    inv_mass = (1.0 / model.mass)[:, None]
    force = np.zeros_like(x)
    for _ in range(steps):
        internal_forces(model, x, v, out=force)
        v = v + dt * (force * inv_mass + model.gravity)
        x = x + dt * v
    return x


# --- the measurements ------------------------------------------------------------------------

def _distance(a, b) -> float:
    return float(np.linalg.norm(a - b, axis=1).max())


def explicit_row(n: int, steps: int, windows: int) -> dict:
    model = free_cube_model(n, damped=True)
    lattice = peer_lattice(model)
    engines = {"ours": _Ours(model, "explicit-euler", EXPLICIT_DT),
               "newton": _NewtonSolver(lattice, EXPLICIT_DT, "semi-implicit"),
               "warp": _WarpEuler(lattice, EXPLICIT_DT)}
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
            measured[it] = _timed_run(_NewtonSolver(lattice, IMPLICIT_DT, "vbd", it), IMPLICIT_STEPS)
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
    exact = _Ours(model, "implicit-euler", IMPLICIT_DT, **EXACT_OPTIONS)
    exact.step(IMPLICIT_STEPS)
    reference = exact.positions()
    # warm-up runs compile and load the kernels; each timed run starts from the initial state
    _Ours(model, "implicit-euler", IMPLICIT_DT).step(2)
    _NewtonSolver(lattice, IMPLICIT_DT, "vbd", 1)
    runs = {"ours": lambda: _Ours(model, "implicit-euler", IMPLICIT_DT)}
    for it in VBD_ITERATIONS:
        runs[f"vbd{it}"] = lambda it=it: _NewtonSolver(lattice, IMPLICIT_DT, "vbd", it)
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
