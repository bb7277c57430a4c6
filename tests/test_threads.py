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


@needs_two
def test_threaded_forces_and_hessian_product_match_the_serial_scatter_bit_for_bit(two_threads):
    from softbody_app.core.pcg import hessian_product, hessian_product_threaded
    from softbody_app.core.spring_forces import add_spring_forces, spring_forces_threaded

    model = Simulation.from_scene(_one_cube("explicit-euler", 0.001)).model
    rng = np.random.default_rng(3)
    x = model.rest_positions + 0.05 * rng.standard_normal(model.rest_positions.shape)
    v = rng.standard_normal(x.shape)
    serial = np.zeros_like(x)
    add_spring_forces(x, v, model.spring_ends, model.rest_length, model.spring_stiffness,
                      model.spring_damping, serial)
    adj = parallel.incidence(model.spring_ends, model.num_particles)
    threaded = np.full_like(x, np.nan)
    spring_forces_threaded(x, v, model.spring_ends, model.rest_length, model.spring_stiffness,
                           model.spring_damping, adj.offsets, adj.spring, adj.sign, adj.force, threaded)
    assert threaded.tobytes() == serial.tobytes()
    # internal forces sum to zero (Newton's third law), to round-off
    assert np.abs(threaded.sum(axis=0)).max() < 1e-9 * np.abs(threaded).max() * len(x)

    blocks = rng.standard_normal((model.num_springs, 6))
    p = rng.standard_normal(x.shape)
    serial = np.empty_like(x)
    hessian_product(model.spring_ends, blocks, model.mass, p, serial)
    threaded = np.empty_like(x)
    hessian_product_threaded(model.spring_ends, blocks, model.mass, p, threaded,
                             adj.offsets, adj.spring, adj.sign, adj.force)
    assert threaded.tobytes() == serial.tobytes()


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


def test_incidence_lists_each_particles_springs_in_spring_order():
    model = Simulation.from_scene(load_preset("plane").with_values({"body.n": 3})).model
    adj = parallel.incidence(model.spring_ends, model.num_particles)
    ends = model.spring_ends
    for i in range(model.num_particles):
        springs = adj.spring[adj.offsets[i]:adj.offsets[i + 1]]
        expected = np.flatnonzero((ends[:, 0] == i) | (ends[:, 1] == i))
        assert springs.tolist() == expected.tolist()
        signs = adj.sign[adj.offsets[i]:adj.offsets[i + 1]]
        assert (signs == np.where(ends[springs, 0] == i, 1.0, -1.0)).all()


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
