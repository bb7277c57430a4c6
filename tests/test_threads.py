"""Thread-parallel kernels: the same bits on 1, 2 and 3 threads, and the thread controls."""
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from softbody_app.core import Simulation, load_preset, parallel
from softbody_app.core.errors import SceneError

ROOT = Path(__file__).resolve().parent.parent
HERE = Path(__file__).resolve().parent

# every case is above the small-scene threshold, so 2 and 3 threads run the threaded kernels;
# each starts close to what it lands on, so contact is inside the compared steps
N = 12  # 1728 particles


def _one_cube(integrator, dt):
    scene = load_preset("plane").with_values({
        "body.n": N, "body.rotation": 0.0, "body.center": [0.0, 1.6, 0.0], "body.velocity": [1.0, -3.0, 0.5],
        "solver.integrator": integrator, "solver.dt": dt})
    return scene


def _two_cubes():
    scene = load_preset("two-cubes")
    upper = dataclasses.replace(scene.bodies[1], center=(0.0, 5.6, 0.0), velocity=(0.0, -4.0, 0.0))
    return scene.replace(bodies=(scene.bodies[0], upper))


CASES = {  # name: (scene, steps)
    "explicit-euler": (lambda: _one_cube("explicit-euler", 0.001), 250),
    "rk4": (lambda: _one_cube("rk4", 0.002), 120),
    "implicit-euler": (lambda: _one_cube("implicit-euler", 1 / 60), 15),
    "two-cubes": (_two_cubes, 250),
}


def run_cases(threads: int) -> dict:
    """Each case's final state as hex bytes, with what shows the run did what it should."""
    out = {}
    for name, (make, steps) in CASES.items():
        sim = Simulation.from_scene(make())
        sim.threads = threads
        sim.step(steps)
        x, v = sim.state.x, sim.state.v
        body = np.asarray(sim.model.body) if sim.model.body is not None else np.zeros(len(x), int)
        out[name] = {"state": (x.tobytes() + v.tobytes()).hex(), "in_use": sim.threads_in_use,
                     "lowest": float(x[:, 1].min()), "last_body_vy": float(v[body == body.max(), 1].mean()),
                     "cg_iterations": sim.stats.get("cg_iterations", 0)}
    return out


def _in_subprocess(threads: int) -> dict:
    code = (f"import sys; sys.path.insert(0, {str(HERE)!r}); import json, test_threads; "
            f"print(json.dumps(test_threads.run_cases({threads})))")
    env = dict(os.environ, NUMBA_NUM_THREADS="3", PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=1800, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def runs():
    return {threads: _in_subprocess(threads) for threads in (1, 2, 3)}


@pytest.mark.parametrize("case", list(CASES))
def test_final_state_is_the_same_bits_on_1_2_and_3_threads(runs, case):
    for threads in (1, 2, 3):
        assert runs[threads][case]["in_use"] == threads
    one = runs[1][case]["state"]
    assert runs[2][case]["state"] == one
    assert runs[3][case]["state"] == one


def test_the_compared_runs_reach_their_contact(runs):
    """The bit-for-bit comparison covers contact: the cubes reached the plane (y = -1 m, within
    its contact tolerance), implicit Euler's Newton steps ran CG, and the dropped cube of two
    was slowed by the lower one."""
    result = runs[1]
    for case in ("explicit-euler", "rk4", "implicit-euler"):
        assert result[case]["lowest"] < -0.98, case
    assert result["implicit-euler"]["cg_iterations"] > 0
    # falling freely it would reach -6.45 m/s; the lower cube slowed it below its start speed
    assert result["two-cubes"]["last_body_vy"] > -4.0


# --- the kernels, in this process ---------------------------------------------------------
needs_two = pytest.mark.skipif(parallel.available_threads() < 2, reason="numba has one thread here")


@pytest.fixture
def two_threads():
    parallel.use_threads(2)
    yield
    parallel.use_threads(1)


def _deformed(model, seed):
    """A state well off rest (springs stretched and compressed) with random velocities."""
    rng = np.random.default_rng(seed)
    x = model.rest_positions + 0.3 * model.size / model.n * rng.standard_normal(model.rest_positions.shape)
    return rng, x, rng.standard_normal(x.shape)


def _serial_and_blocked(model, x, v, rng, plan):
    """Each spring pass by the serial kernel and by the blocked one over ``plan``, as bytes."""
    from softbody_app.core import implicit_terms as terms
    from softbody_app.core.pcg import hessian_product, hessian_product_blocked
    from softbody_app.core.spring_forces import (add_spring_forces, spring_accelerations_blocked,
                                                 spring_forces_blocked)

    ends, rest, k, d = model.spring_ends, model.rest_length, model.spring_stiffness, model.spring_damping
    out = {"serial": {}, "blocked": {}}
    serial = np.zeros_like(x)
    add_spring_forces(x, v, ends, rest, k, d, serial)
    blocked = np.full_like(x, np.nan)
    spring_forces_blocked(x, v, ends, rest, k, d, *plan.arrays(), blocked)
    out["serial"]["forces"], out["blocked"]["forces"] = serial, blocked
    inv_mass = (1.0 / model.mass)[:, None]
    force, accel = np.full_like(x, np.nan), np.full_like(x, np.nan)
    spring_accelerations_blocked(x, v, ends, rest, k, d, *plan.arrays(), inv_mass, model.gravity, force, accel)
    out["serial"]["fused forces"], out["blocked"]["fused forces"] = serial, force
    out["serial"]["accelerations"] = serial * inv_mass + model.gravity
    out["blocked"]["accelerations"] = accel

    blocks = rng.standard_normal((model.num_springs, 6))
    serial, blocked = np.empty_like(x), np.full_like(x, np.nan)
    hessian_product(ends, blocks, model.mass, v, serial)
    hessian_product_blocked(ends, blocks, model.mass, v, blocked, *plan.arrays())
    out["serial"]["product"], out["blocked"]["product"] = serial, blocked

    h = 0.01
    u0 = np.empty((model.num_springs, 3))
    terms._spring_directions(model.rest_positions, ends, u0)
    x0, xhat = model.rest_positions, model.rest_positions + h * v
    serial, blocked = np.empty_like(x), np.full_like(x, np.nan)
    e_serial = terms._potential_and_gradient(x, x0, xhat, model.mass, ends, rest, k, d, u0, h, serial, True)
    e_blocked = terms._potential_and_gradient_blocked(x, x0, xhat, model.mass, ends, rest, k, d, u0, h, blocked,
                                                      *plan.arrays(), plan.energy)
    out["serial"]["gradient"], out["blocked"]["gradient"] = serial, blocked
    out["serial"]["energy"], out["blocked"]["energy"] = np.float64(e_serial), np.float64(e_blocked)

    for clamp in (False, True):
        hs, hb = np.empty((model.num_springs, 6)), np.full((model.num_springs, 6), np.nan)
        ds, db = np.empty((len(x), 6)), np.full((len(x), 6), np.nan)
        terms._spring_hessian_blocks(x, model.mass, ends, rest, k, d, u0, h, clamp, hs, ds)
        terms._spring_hessian_blocks_blocked(x, model.mass, ends, rest, k, d, u0, h, clamp, hb, db, *plan.arrays())
        out["serial"][f"blocks {clamp}"], out["blocked"][f"blocks {clamp}"] = hs, hb
        out["serial"][f"diagonal {clamp}"], out["blocked"][f"diagonal {clamp}"] = ds, db
    return {kind: {name: a.tobytes() for name, a in values.items()} for kind, values in out.items()}


@needs_two
@pytest.mark.parametrize("threads", [1, 2])
def test_blocked_spring_passes_give_the_serial_scatter_bits_for_any_cut(threads):
    model = Simulation.from_scene(_one_cube("explicit-euler", 0.001)).model
    rng, x, v = _deformed(model, 3)
    parallel.use_threads(threads)
    try:
        for count in (1, 2, 3, 7):
            plan = parallel.SpringBlocks(model.spring_ends, model.num_particles, count)
            assert plan.count == count
            assert len(plan.incoming) > 0 or count == 1  # springs do cross the cuts
            result = _serial_and_blocked(model, x, v, rng, plan)
            for name, serial in result["serial"].items():
                assert result["blocked"][name] == serial, (count, name)
    finally:
        parallel.use_threads(1)


@needs_two
def test_blocked_forces_are_the_scatters_for_springs_in_any_direction(two_threads):
    """Springs whose second end comes first (incoming from a later block), several springs on
    one pair, particles with no spring; unsorted springs fall back to one block."""
    from softbody_app.core.spring_forces import add_spring_forces, spring_forces_blocked

    rng = np.random.default_rng(11)
    n, springs = 300, 2000
    ends = rng.integers(0, n - 40, size=(springs, 2))  # the last 40 particles have none
    ends = ends[np.argsort(ends[:, 0], kind="stable")]
    assert (ends[:, 1] < ends[:, 0]).any()
    x, v = rng.standard_normal((n, 3)), rng.standard_normal((n, 3))
    rest, k, d = rng.uniform(0.1, 1.0, springs), rng.uniform(1.0, 100.0, springs), rng.uniform(0, 1, springs)
    serial = np.zeros_like(x)
    add_spring_forces(x, v, ends, rest, k, d, serial)
    for count in (1, 2, 5, 16):
        plan = parallel.SpringBlocks(ends, n, count)
        later = plan.incoming[plan.later[0]:plan.inbound[1]]
        assert count == 1 or len(later) > 0  # block 0 takes springs owned by later blocks
        blocked = np.full_like(x, np.nan)
        spring_forces_blocked(x, v, ends, rest, k, d, *plan.arrays(), blocked)
        assert blocked.tobytes() == serial.tobytes(), count
    shuffled = rng.permutation(springs)
    assert parallel.SpringBlocks(ends[shuffled], n, 4).count == 1


def test_each_block_takes_every_spring_touching_it_in_spring_order():
    model = Simulation.from_scene(load_preset("plane").with_values({"body.n": 5})).model
    ends = model.spring_ends
    plan = parallel.SpringBlocks(ends, model.num_particles, 3)
    assert plan.particles[0] == 0 and plan.particles[-1] == model.num_particles
    for k in range(plan.count):
        lo, hi = plan.particles[k], plan.particles[k + 1]
        own = np.arange(plan.springs[k], plan.springs[k + 1])
        assert ((ends[own, 0] >= lo) & (ends[own, 0] < hi)).all()
        # the own springs up to ``inside`` (and only those) have both ends in the block
        both = (ends[own, 1] >= lo) & (ends[own, 1] < hi)
        unchecked = plan.inside[k] - plan.springs[k]
        assert both[:unchecked].all() and (unchecked == len(own) or not both[unchecked])
        if k < plan.count - 1:  # lattice springs point forward: all but the last block have leavers
            assert 0 < unchecked < len(own)
        before = plan.incoming[plan.inbound[k]:plan.later[k]].astype(np.int64)
        after = plan.incoming[plan.later[k]:plan.inbound[k + 1]].astype(np.int64)
        touching = np.flatnonzero(((ends[:, 0] >= lo) & (ends[:, 0] < hi)) | ((ends[:, 1] >= lo) & (ends[:, 1] < hi)))
        # the block's pass visits exactly the springs touching it, in spring order
        assert np.concatenate([before, own, after]).tolist() == touching.tolist()
        assert ((ends[before, 1] >= lo) & (ends[before, 1] < hi)).all()


def test_spring_forces_are_minus_the_energy_gradient(two_threads):
    """The blocked kernel on two threads against central differences of the spring energy
    (dampers off: v = 0), on a state with stretched and compressed springs."""
    from softbody_app.core.spring_forces import internal_forces, spring_energy

    model = Simulation.from_scene(_one_cube("explicit-euler", 0.001)).model
    assert parallel.threaded()
    rng, x, _v = _deformed(model, 7)
    force = internal_forces(model, x, np.zeros_like(x))
    coefficients = (model.spring_ends, model.rest_length, model.spring_stiffness)
    step = 1e-6 * model.size / model.n
    scale = np.abs(force).max()
    for i in rng.choice(model.num_particles, 6, replace=False):
        for c in range(3):
            plus, minus = x.copy(), x.copy()
            plus[i, c] += step
            minus[i, c] -= step
            slope = (spring_energy(plus, *coefficients) - spring_energy(minus, *coefficients)) / (2 * step)
            assert abs(force[i, c] + slope) <= 1e-5 * scale, (i, c)


def test_blocked_gradient_and_hessian_product_are_the_potentials_derivatives(two_threads):
    """Implicit Euler's E on two threads: its gradient against central differences of E, and
    H p from the exact blocks against the change of the gradient along p."""
    from softbody_app.core import implicit_terms as terms
    from softbody_app.core.pcg import hessian_product_blocked

    model = Simulation.from_scene(_one_cube("implicit-euler", 1 / 60)).model
    rng, x, v = _deformed(model, 9)
    ends, rest, k, d = model.spring_ends, model.rest_length, model.spring_stiffness, model.spring_damping
    h = 1 / 60
    u0 = np.empty((model.num_springs, 3))
    terms.spring_directions(model.rest_positions, ends, u0)
    x0, xhat = model.rest_positions, model.rest_positions + h * v
    args = (x0, xhat, model.mass, ends, rest, k, d, u0, h)

    def gradient(at):
        out = np.empty_like(at)
        terms.potential_and_gradient(at, *args, out)
        return out

    grad = gradient(x)
    step = 1e-6 * model.size / model.n
    for i in rng.choice(model.num_particles, 4, replace=False):
        for c in range(3):
            plus, minus = x.copy(), x.copy()
            plus[i, c] += step
            minus[i, c] -= step
            slope = (terms.potential(plus, *args) - terms.potential(minus, *args)) / (2 * step)
            assert abs(grad[i, c] - slope) <= 1e-6 * np.abs(grad).max(), (i, c)

    blocks, diagonal = np.empty((model.num_springs, 6)), np.empty((len(x), 6))
    terms.spring_hessian_blocks(x, model.mass, ends, rest, k, d, u0, h, False, blocks, diagonal)
    p = rng.standard_normal(x.shape)
    product = np.empty_like(x)
    plan = parallel.spring_blocks(ends, model.num_particles)
    assert plan.count == 2
    hessian_product_blocked(ends, blocks, model.mass, p, product, *plan.arrays())
    eps = 1e-6 * model.size / model.n
    change = (gradient(x + eps * p) - gradient(x - eps * p)) / (2 * eps)
    assert np.abs(product - change).max() <= 1e-6 * np.abs(product).max()
    # the preconditioner's diagonal is H's own-particle blocks: with the clamped blocks (which
    # the diagonal always takes), H e_(i,c) at particle i is column c of diagonal block i
    terms.spring_hessian_blocks(x, model.mass, ends, rest, k, d, u0, h, True, blocks, diagonal)
    full = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])
    for i in rng.choice(model.num_particles, 4, replace=False):
        for c in range(3):
            unit = np.zeros_like(x)
            unit[i, c] = 1.0
            hessian_product_blocked(ends, blocks, model.mass, unit, product, *plan.arrays())
            assert np.allclose(product[i], diagonal[i, full[c]], rtol=1e-12, atol=0.0), (i, c)


@needs_two
def test_threaded_dot_is_the_serial_chunked_sum_and_accurate(two_threads):
    rng = np.random.default_rng(5)
    for rows in (1, parallel.CHUNK - 1, parallel.CHUNK, 10 * parallel.CHUNK + 7):
        a = rng.standard_normal((rows, 3))
        b = rng.standard_normal((rows, 3))
        threaded = parallel.dot_threaded(a, b)
        assert threaded == parallel.dot(a, b)
        exact = float(np.sum(a.astype(np.longdouble) * b))
        assert abs(threaded - exact) <= 1e-12 * max(1.0, np.abs(a * b).sum())


@needs_two
@pytest.mark.parametrize("threads", [1, 2])
def test_the_divergence_check_finds_the_fastest_particle_and_any_non_finite_value(threads):
    rng = np.random.default_rng(13)
    rows = 10 * parallel.CHUNK + 5
    x, v = rng.standard_normal((rows, 3)), rng.standard_normal((rows, 3))
    v[3 * parallel.CHUNK + 1] = [30.0, -40.0, 0.0]  # the fastest: 50 m/s
    parallel.use_threads(threads)
    try:
        assert parallel.speed_check(x, v) == (True, 2500.0)
        for array, row, value in ((x, parallel.CHUNK - 1, np.nan), (v, rows - 1, -np.inf), (x, 0, np.inf)):
            bad = array.copy()
            bad[row, 2] = value
            pair = (bad, v) if array is x else (x, bad)
            assert parallel.speed_check(*pair)[0] is False, (row, value)
        assert parallel.speed_check(np.zeros((0, 3)), np.zeros((0, 3))) == (True, 0.0)
    finally:
        parallel.use_threads(1)


# --- the controls -------------------------------------------------------------------------
def test_small_models_stay_on_one_thread_and_larger_use_what_is_asked():
    small = Simulation.from_scene(load_preset("plane"))  # 1000 particles
    assert small.model.num_particles < parallel.SMALL_SCENE_PARTICLES
    small.threads = parallel.available_threads()
    assert small.threads_in_use == 1
    large = Simulation.from_scene(load_preset("plane").with_values({"body.n": N}))
    assert large.threads_in_use == parallel.available_threads()  # default: every core
    large.threads = 1
    assert large.threads_in_use == 1


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, parallel.available_threads() + 1])
def test_a_bad_thread_count_is_refused_naming_the_key(bad):
    with pytest.raises(SceneError, match=r"^solver\.threads: must be an integer in \[1, \d+\]"):
        load_preset("plane").with_values({"solver.threads": bad})
    model = Simulation.from_scene(load_preset("plane")).model
    with pytest.raises(ValueError, match=r"^threads: must be an integer in \[1, \d+\]"):
        Simulation(model, threads=bad)


def test_cli_threads_flag_is_checked_with_one_line_and_exit_2():
    too_many = parallel.available_threads() + 1
    done = subprocess.run([sys.executable, "-m", "softbody_app", "simulate", "--preset", "plane",
                           "--duration", "0.002", "--threads", str(too_many)],
                          capture_output=True, text=True, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "--threads" in lines[0] and f"got {too_many}" in lines[0]
    assert "Traceback" not in done.stderr
