"""The two-level preconditioner: its coarse matrix, its solves, and what it buys."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from softbody_app.bench.perf import same_jelly_values
from softbody_app.core import Simulation, build_model, load_preset
from softbody_app.core.coarse_level import (CoarseLevel, banded_to_dense, coarse_bandwidth, coarse_matrix,
                                            lattice_aggregates)
from softbody_app.core.implicit_euler import ImplicitEuler
from softbody_app.core.implicit_terms import spring_directions
from softbody_app.core.pcg import NO_COARSE_LEVEL, FilteredPCG
from softbody_app.core.scene import Scene


def _jelly(n, **values):
    """The same-jelly material on an n-lattice, free in space (``same_jelly_values``)."""
    return build_model(Scene().with_values({"colliders": [], "body.center": [0.0, 0.0, 0.0],
                                            **same_jelly_values(n), **values}))


def _filter_matrix(mode, normal):
    """The contact filter S as a sparse (3N, 3N) matrix: I free, I - n n^T sliding, 0 sticking."""
    S = np.repeat(np.eye(3)[None], len(mode), axis=0)
    S[mode == 2] = 0.0
    S[mode == 1] -= normal[mode == 1, :, None] * normal[mode == 1, None, :]
    return sp.block_diag(list(S), format="csr")


def _filter(n, rng):
    """Contact modes and normals for n particles: some sticking, some sliding on tilted planes."""
    mode = np.zeros(n, dtype=np.int8)
    normal = np.zeros((n, 3))
    mode[:9] = 2
    mode[9:30] = 1
    tilted = rng.standard_normal((21, 3)) + [0.0, 3.0, 0.0]
    normal[9:30] = tilted / np.linalg.norm(tilted, axis=1)[:, None]
    return mode, normal, _filter_matrix(mode, normal)


def _system(model, seed):
    """A deformed state's clamped Hessian, as the solver's spring blocks and as a SciPy matrix."""
    rng = np.random.default_rng(seed)
    x = model.rest_positions + 0.03 * rng.standard_normal(model.rest_positions.shape)
    solver = ImplicitEuler(model)
    spring_directions(model.rest_positions, model.spring_ends, solver._u0)
    H = solver.hessian(x, 1 / 60, clamp=True)
    return solver, H, rng


def test_coarse_matrix_is_the_galerkin_product_of_the_filtered_hessian():
    """A_c = Z^T S H S Z, with Z the aggregates' translations, against SciPy's sparse
    products; n = 5 with edge 2 leaves thinner aggregates at the far faces."""
    model = _jelly(5)
    solver, H, rng = _system(model, 1)
    mode, normal, S = _filter(model.num_particles, rng)
    aggregate, count = lattice_aggregates(5, 2)
    assert count == 27 and np.bincount(aggregate).min() == 1 and np.bincount(aggregate).max() == 8
    rows = np.repeat(3 * np.arange(model.num_particles), 3) + np.tile(np.arange(3), model.num_particles)
    cols = np.repeat(3 * aggregate, 3) + np.tile(np.arange(3), model.num_particles)
    Z = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(3 * model.num_particles, 3 * count))
    expected = (Z.T @ S @ H @ S @ Z).toarray()
    # its lower triangle by columns, as wide as the bandwidth the lattice allows
    width = coarse_bandwidth(5, 2) + 1
    assert np.all(expected[np.abs(np.subtract.outer(np.arange(3 * count), np.arange(3 * count))) >= width] == 0)
    band = np.zeros((3 * count, width))
    coarse_matrix(model.spring_ends, solver._blocks, model.mass, aggregate, mode, normal, band)
    out = banded_to_dense(band)
    assert np.abs(out - expected).max() < 1e-10 * np.abs(expected).max()
    # without contact only the springs between aggregates load it: the body's translation
    # (every aggregate moving together) sees the mass alone
    free = np.zeros_like(mode)
    coarse_matrix(model.spring_ends, solver._blocks, model.mass, aggregate, free, normal, band)
    out = banded_to_dense(band)
    together = np.tile(np.eye(3), (count, 1))
    assert np.allclose(together.T @ out @ together, model.mass.sum() * np.eye(3), rtol=1e-10)


def test_two_level_pcg_matches_the_sparse_direct_solve_in_fewer_iterations():
    """With the coarse level, PCG still solves S H S y = S b exactly (some particles
    sticking, some sliding), keeps the constraints at every iterate, and needs fewer
    iterations than block Jacobi alone."""
    model = _jelly(8)
    solver, H, rng = _system(model, 2)
    n = model.num_particles
    mode, normal, S = _filter(n, rng)
    b = rng.standard_normal((n, 3))
    A = (S @ H @ S + sp.identity(3 * n) - S).tocsc()
    expected = spla.spsolve(A, S @ b.ravel()).reshape(-1, 3)
    coarse = CoarseLevel(model, edge=2)
    coarse.update(model, solver._blocks, mode, normal)
    counts = {}
    for name, level in (("one", NO_COARSE_LEVEL),
                        ("two", (coarse.aggregate, coarse.factor, coarse.rhs, coarse.solution))):
        y = np.zeros_like(b)
        counts[name] = FilteredPCG(model).solve(solver._blocks, solver._diagonal, b, y,
                                                mode, normal, 1e-12, 0.0, 1000, level)
        assert 0 < counts[name] < 1000
        assert np.abs(y - expected).max() < 1e-9 * np.abs(expected).max(), name
        assert np.abs(y[:9]).max() == 0.0
        assert np.abs(np.einsum("ij,ij->i", y[9:30], normal[9:30])).max() < 1e-12
    assert counts["two"] < 0.7 * counts["one"], counts


def test_aggregates_held_by_contact_leave_the_coarse_level_well_posed():
    """An aggregate whose particles all stick has no coarse motion, and one whose particles
    all slide on one plane has none along its normal: A_c is then singular, and the coarse
    level must drop those unknowns rather than fail or divide by zero.  PCG then still
    solves the filtered system exactly."""
    model = _jelly(8)
    solver, H, rng = _system(model, 3)
    n = model.num_particles
    aggregate, _ = lattice_aggregates(8, 2)
    mode = np.zeros(n, dtype=np.int8)
    normal = np.zeros((n, 3))
    mode[aggregate == 0] = 2                      # the whole corner aggregate sticks
    mode[aggregate == 1] = 1                      # its neighbour slides on the plane y = const
    normal[aggregate == 1] = [0.0, 1.0, 0.0]
    S = _filter_matrix(mode, normal)
    coarse = CoarseLevel(model, edge=2)
    coarse.update(model, solver._blocks, mode, normal)
    # well conditioned, not merely factorisable (a shift of the singular A_c would be)
    pivots = coarse.factor[:, 0]
    assert np.all(np.isfinite(coarse.factor)) and pivots.min() > 1e-3 * pivots.max()
    b = rng.standard_normal((n, 3))
    A = (S @ H @ S + sp.identity(3 * n) - S).tocsc()
    expected = spla.spsolve(A, S @ b.ravel()).reshape(-1, 3)
    y = np.zeros_like(b)
    iterations = FilteredPCG(model).solve(solver._blocks, solver._diagonal, b, y, mode, normal, 1e-12, 0.0,
                                          1000, (coarse.aggregate, coarse.factor, coarse.rhs, coarse.solution))
    assert 0 < iterations < 1000
    assert np.abs(y - expected).max() < 1e-9 * np.abs(expected).max()
    assert np.abs(y[mode == 2]).max() == 0.0 and np.abs(y[mode == 1, 1]).max() < 1e-12


def _rest_pose_iterations(n, edge):
    """PCG iterations to a relative residual of 1e-6 on M + h^2 K + h D at the rest pose of
    the same jelly on an n-lattice (h = 1/60 s), for a smooth right-hand side: gravity's
    impulse plus a slow shear, the slow errors block Jacobi is poor at.  ``edge``: the
    coarse level's aggregate edge, or None for block Jacobi alone."""
    model = _jelly(n)
    solver = ImplicitEuler(model)
    x = model.rest_positions
    rng = np.random.default_rng(n)
    spring_directions(x + 1e-3 * rng.standard_normal(x.shape), model.spring_ends, solver._u0)
    solver._assemble(x, 1 / 60, True)
    b = model.mass[:, None] * np.column_stack([np.sin(x[:, 1]), -9.8 / 60 + 0 * x[:, 0], np.cos(x[:, 2])])
    mode = np.zeros(model.num_particles, dtype=np.int8)
    normal = np.zeros((model.num_particles, 3))
    level = NO_COARSE_LEVEL
    if edge is not None:
        c = CoarseLevel(model, edge)
        c.update(model, solver._blocks, mode, normal)
        level = (c.aggregate, c.factor, c.rhs, c.solution)
    y = np.zeros_like(b)
    return FilteredPCG(model).solve(solver._blocks, solver._diagonal, b, y,
                                    mode, normal, 1e-6, 0.0, 1000, level)


def test_coarse_level_holds_cg_iterations_nearly_flat_as_the_same_jelly_is_refined():
    """h^2 k / m grows as n^2 on a refined jelly, and block Jacobi's iterations with it,
    about as n (50 and 93 at n = 16 and 30).  The coarse correction over aggregates of a
    fixed 4^3 particles removes the slow errors that cross them; what is left is the
    error inside an aggregate, the same at every n, so its iterations hardly grow (27
    and 33)."""
    one = {n: _rest_pose_iterations(n, None) for n in (16, 30)}
    two = {n: _rest_pose_iterations(n, 4) for n in (16, 30)}
    assert one[30] > 1.6 * one[16], one                      # the problem the coarse level is for
    assert two[16] < 0.6 * one[16], (one, two)
    assert two[30] < 0.45 * one[30], (one, two)
    assert two[30] < 1.35 * two[16], (one, two)


@pytest.mark.parametrize("preset, start", [("plane", {"body.center": [0.0, 2.0, 0.0]}), ("bowl", {})])
def test_a_run_with_the_coarse_level_lands_where_block_jacobi_does(preset, start):
    """The preconditioner changes how CG gets there, not the steps: a cube of 1000 kg on
    a 8^3 lattice pressed onto the plane, or dropped into the bowl (contact normals that
    differ from particle to particle), solved tightly, ends in the same state either way
    after 30 steps, contact steps among them."""
    scene = load_preset(preset).with_values({"body.n": 8, "body.mass": 1000.0 / 512, "body.velocity": [0.0, -3.0, 0.0],
                                             "solver.integrator": "implicit-euler", "solver.dt": 1 / 60, **start})
    ends = {}
    for level in ("on", "off"):
        sim = Simulation.from_scene(scene)
        sim.set_integrator("implicit-euler", newton_tolerance=1e-8, cg_tolerance=1e-10, coarse_level=level)
        contact_steps = 0
        for _ in range(30):
            sim.step(1)
            contact_steps += sim.integrator.last_step["contacts"] > 0
        assert contact_steps >= 5
        assert (sim.integrator.counters["coarse_level_steps"] > 0) == (level == "on")
        ends[level] = sim.state.x
    assert np.abs(ends["on"] - ends["off"]).max() < 1e-6


@pytest.mark.parametrize("n, dt, expected", [(10, 1 / 60, False), (10, 0.005, False), (10, 0.1, False),
                                             (12, 1 / 60, False), (16, 1 / 60, True), (30, 1 / 60, True)])
def test_auto_adds_the_coarse_level_where_a_step_is_stiff_against_the_masses(n, dt, expected):
    """h^2 k / m of the same jelly: 17.8 at n = 10 and 1/60 s, 1.6 at 5 ms (block Jacobi
    needs ~10 CG iterations per Newton iteration there, and the coarse level costs more
    than it saves), 25 at n = 12, 44 at n = 16, 149 at n = 30 (block Jacobi: 34).  At
    0.1 s the n = 10 cube is stiff (640) but small: its coarse solve costs what it saves."""
    model = _jelly(n)
    solver = ImplicitEuler(model)
    interior = (6 + 20 + 6) * 2000.0   # an inner particle's structural, shear and bending springs
    ratio = dt * dt * interior * (9.0 / (n - 1)) / (1000.0 / n ** 3)
    assert solver.stiffness_ratio(dt) == pytest.approx(ratio, rel=1e-12)
    assert solver.uses_coarse_level(dt) is expected
    with pytest.raises(ValueError, match="coarse_level: must be one of auto, on, off"):
        ImplicitEuler(model, coarse_level="always")
