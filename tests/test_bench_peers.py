"""The peers bench: its skip without the extra, and the lattice every peer is handed.

The parts that need warp-lang and newton (the ``peers`` extra, not installed in CI) skip
here unless they are installed; the rest runs everywhere.
"""
from __future__ import annotations

import sys

import numpy as np
import pytest

from softbody_app.bench.peer_engines import symplectic_euler
from softbody_app.bench.peer_lattice import free_cube_model, peer_lattice, spring_coloring
from softbody_app.bench.peers import SKIP_LINE, missing_extra
from softbody_app.cli.main import main
from softbody_app.core import Simulation


@pytest.fixture
def no_extra(monkeypatch):
    """warp and newton made unimportable, as in an install without the extra."""
    monkeypatch.setitem(sys.modules, "warp", None)
    monkeypatch.setitem(sys.modules, "newton", None)


def test_peers_section_without_the_extra_prints_one_line_and_exits_0(no_extra, tmp_path, capsys):
    out = tmp_path / "bench"
    assert missing_extra() == "warp"
    assert main(["bench", "--only", "peers", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert captured.out == SKIP_LINE + "\n"
    assert captured.err == ""
    assert not (out / "peers.md").exists()


def test_peers_skip_leaves_the_other_timed_sections_to_run(no_extra, tmp_path, capsys, monkeypatch):
    from softbody_app.cli import bench_command

    ran = []
    monkeypatch.setattr(bench_command, "_run_timed_section",
                        lambda section, quick, threads=None: ran.append(section) or f"# {section}\n")
    assert main(["bench", "--only", "bodies,peers", "--no-progress", "--out", str(tmp_path)]) == 0
    assert ran == ["bodies"]
    assert SKIP_LINE in capsys.readouterr().out.splitlines()
    assert (tmp_path / "bodies.md").read_text() == "# bodies\n"


def _lattice_counts(n: int) -> dict:
    """Springs of an n-cube lattice by rest length in units of the spacing h."""
    return {1.0: 3 * n * n * (n - 1),                                   # structural
            np.sqrt(2.0): 6 * n * (n - 1) ** 2,                         # face diagonals
            np.sqrt(3.0): 4 * (n - 1) ** 3,                             # body diagonals
            2.0: 3 * n * n * (n - 2)}                                   # bending


@pytest.mark.parametrize("n", [3, 5])
def test_peer_lattice_is_our_lattice(n):
    model = free_cube_model(n, damped=True)
    lattice = peer_lattice(model)
    assert lattice.num_particles == n ** 3 == model.num_particles
    assert lattice.num_springs == model.num_springs == sum(_lattice_counts(n).values())
    assert lattice.spring_indices.dtype == np.int32
    np.testing.assert_array_equal(lattice.ends, model.spring_ends)  # flat list: a0, b0, a1, b1, ...
    pairs = {tuple(sorted(p)) for p in lattice.ends.tolist()}
    assert len(pairs) == lattice.num_springs and all(a != b for a, b in pairs)
    # rest lengths are the rest distances, and fall on the lattice's four spring lengths
    x = lattice.positions
    distance = np.linalg.norm(x[lattice.ends[:, 0]] - x[lattice.ends[:, 1]], axis=1)
    np.testing.assert_allclose(lattice.rest_length, distance, rtol=0, atol=1e-12)
    h = model.size / (n - 1)
    for ratio, count in _lattice_counts(n).items():
        assert np.sum(np.isclose(lattice.rest_length, ratio * h)) == count
    np.testing.assert_array_equal(lattice.stiffness, model.spring_stiffness)
    assert (lattice.damping == 60.0).all() and (peer_lattice(free_cube_model(n)).damping == 0.0).all()
    # the spin: v = omega x (x - centre), which the peers take as their initial velocity
    omega = np.array([1.0, 3.0, 0.5])
    np.testing.assert_allclose(lattice.velocities, np.cross(omega, x - x.mean(axis=0)), atol=1e-12)
    assert lattice.mass.sum() == pytest.approx(n ** 3) and (lattice.gravity == 0.0).all()


def test_spring_coloring_puts_no_spring_inside_a_group():
    lattice = peer_lattice(free_cube_model(6))
    groups = spring_coloring(lattice.num_particles, lattice.ends)
    color = np.full(lattice.num_particles, -1)
    for c, members in enumerate(groups):
        assert len(members) > 0
        assert (color[members] == -1).all()  # a partition: each particle in one group
        color[members] = c
    assert (color >= 0).all()
    assert (color[lattice.ends[:, 0]] != color[lattice.ends[:, 1]]).all()
    # a (1, 1, 1) diagonal and a (2, 0, 0) bending spring meet at every interior particle:
    # fewer than 8 groups cannot separate a 2x2x2 block's mutual diagonals and faces
    assert 8 <= len(groups) <= 27


def test_symplectic_euler_reference_differs_from_explicit_euler_by_h2_a():
    """One step apart, x_se - x_ee = h^2 a(x0, v0): the reference is Newton's scheme."""
    model = free_cube_model(4, damped=True)
    dt = 1e-3
    sim = Simulation(model, "explicit-euler", dt)
    sim.step(200)  # the spin has stretched the springs: forces are not zero any more
    start = sim.state.copy()
    a0 = sim.integrator.accel(start.x, start.v).copy()
    sim.step(1)
    x_se = symplectic_euler(model, 1, dt, start)
    np.testing.assert_allclose(x_se - sim.state.x, dt * dt * a0, rtol=0, atol=1e-13)
    assert np.abs(a0).max() > 1.0  # the check is not vacuous


@pytest.mark.parametrize("cost, expected", [
    (lambda it: 1.0 + it, 4),         # the affine fit is right: its guess is kept
    (lambda it: 3.0 + 0.5 * it, 5),   # cheaper than fitted: walks up
    (lambda it: 1.0 + 2.0 * it, 2),   # dearer than fitted: walks down
    (lambda it: 9.0 + it, 1),         # even one iteration costs more than ours: one
])
def test_equal_time_vbd_keeps_the_most_iterations_within_our_time(monkeypatch, cost, expected):
    from softbody_app.bench import peers

    # a fake VBD whose measured ms per step is cost(iterations); the timed runs fit 1 + it
    monkeypatch.setattr(peers, "NewtonSolver", lambda lattice, dt, kind, it: it)
    monkeypatch.setattr(peers, "_timed_run", lambda it, steps: (cost(it), np.full((1, 3), it)))
    ms = {"ours": 5.5, "vbd10": 11.0, "vbd50": 51.0}
    iterations, t, x = peers._equal_time_vbd(None, ms)
    assert iterations == expected and t == cost(expected) and x[0, 0] == expected
    assert expected == 1 or cost(expected) <= ms["ours"] < cost(expected + 1)


# --- with the extra installed (skipped in CI) ---------------------------------------------------

def _warp():
    wp = pytest.importorskip("warp")
    pytest.importorskip("newton")
    wp.config.log_level = wp.LOG_ERROR
    wp.init()
    return wp


def test_warp_kernel_steps_our_explicit_euler_in_float64():
    _warp()
    from softbody_app.bench.peer_engines import OurSimulation, WarpEuler

    model = free_cube_model(4, damped=True)
    ours, warp_euler = OurSimulation(model, "explicit-euler", 1e-3), WarpEuler(peer_lattice(model), 1e-3)
    for engine in (ours, warp_euler):
        engine.step(40)
    moved = np.linalg.norm(ours.positions() - model.rest_positions, axis=1).max()
    assert moved > 1e-2
    assert np.linalg.norm(warp_euler.positions() - ours.positions(), axis=1).max() < 1e-9


def test_newton_semi_implicit_steps_symplectic_euler_on_our_lattice():
    _warp()
    from softbody_app.bench.peer_engines import NewtonSolver
    from softbody_app.bench.peers import NEWTON_AGREEMENT

    model = free_cube_model(4, damped=True)
    newton = NewtonSolver(peer_lattice(model), 1e-3, "semi-implicit")
    newton.step(40)
    error = np.linalg.norm(newton.positions() - symplectic_euler(model, 40, 1e-3), axis=1).max()
    assert error < NEWTON_AGREEMENT


def test_vbd_on_our_lattice_converges_to_our_backward_euler():
    """VBD's iterations approach our exact backward Euler: the same lattice, the same step."""
    _warp()
    from softbody_app.bench.peer_engines import NewtonSolver, OurSimulation
    from softbody_app.bench.peers import EXACT_OPTIONS, IMPLICIT_DT

    model = free_cube_model(4)
    exact = OurSimulation(model, "implicit-euler", IMPLICIT_DT, **EXACT_OPTIONS)
    exact.step(6)
    distance = {}
    for iterations in (2, 50):
        vbd = NewtonSolver(peer_lattice(model), IMPLICIT_DT, "vbd", iterations)
        vbd.step(6)
        distance[iterations] = np.linalg.norm(vbd.positions() - exact.positions(), axis=1).max()
    moved = np.linalg.norm(exact.positions() - model.rest_positions, axis=1).max()
    assert moved > 0.1
    assert distance[50] < 1e-4 < distance[2]
