"""The multilevel preconditioner: its hierarchy, its symmetry, its solves, and what it buys."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from softbody_app.core import Simulation, load_preset
from softbody_app.core.implicit_euler import ImplicitEuler
from softbody_app.core.implicit_terms import spring_directions
from softbody_app.core import multilevel
from softbody_app.core.multilevel import Multilevel
from softbody_app.core.pcg import NO_COARSE_LEVEL, FilteredPCG
from test_coarse_level import _filter, _filter_matrix, _jelly, _system


def _galerkin_dense(model, H, S, ml):
    """A_1 = Z_1^T S H S Z_1 by SciPy's products, Z_1 the first level's aggregate translations."""
    n = model.num_particles
    rows = np.arange(3 * n)
    cols = 3 * np.repeat(ml.aggregate, 3) + np.tile(np.arange(3), n)
    Z = sp.csr_matrix((np.ones(3 * n), (rows, cols)), shape=(3 * n, 3 * ml.sizes[0]))
    return (Z.T @ S @ H @ S @ Z).toarray()


def _level_dense(ml, level):
    lo, hi = ml.node_offset[level], ml.node_offset[level + 1]
    dense = np.zeros((3 * (hi - lo), 3 * (hi - lo)))
    for p in range(lo, hi):
        for e in range(ml.indptr[p], ml.indptr[p + 1]):
            q = ml.indices[e] - lo
            dense[3 * (p - lo):3 * (p - lo) + 3, 3 * q:3 * q + 3] = ml.values[e].reshape(3, 3)
    return dense


def test_every_level_is_the_galerkin_product_of_the_one_above():
    """A_1 = Z_1^T S H S Z_1 with contacts sticking and sliding on tilted planes, and each
    coarser A_{l+1} = Z^T A_l Z, against dense products; n = 9 leaves thinner aggregates at
    the far faces."""
    model = _jelly(9)
    solver, H, rng = _system(model, 4)
    mode, normal, S = _filter(model.num_particles, rng)
    ml = Multilevel(model, first_edge=2, coarsest_nodes=1)
    assert ml.sizes == [125, 27, 8, 1]
    ml.update(model, solver._blocks, mode, normal)
    expected = _galerkin_dense(model, H, S, ml)
    assert np.allclose(_level_dense(ml, 0), expected, rtol=0, atol=1e-10 * np.abs(expected).max())
    for level in range(ml.num_levels - 1):
        lo, hi = ml.node_offset[level], ml.node_offset[level + 1]
        parent = ml.parent[lo:hi] - hi
        Z = np.kron(np.eye(ml.sizes[level + 1])[parent], np.eye(3))
        coarse = Z.T @ _level_dense(ml, level) @ Z
        assert np.allclose(_level_dense(ml, level + 1), coarse, rtol=0, atol=1e-10 * np.abs(coarse).max())


def test_the_v_cycle_is_symmetric_positive_definite():
    """B_1, one V-cycle over four levels with forward and backward Gauss-Seidel, as a matrix:
    symmetric to rounding and positive definite, so that CG with it keeps its guarantees;
    and closer to A_1^-1 than block Jacobi on A_1 (B_1 A_1's eigenvalues nearer one)."""
    model = _jelly(9)
    solver, H, rng = _system(model, 5)
    mode, normal, S = _filter(model.num_particles, rng)
    ml = Multilevel(model, first_edge=2, coarsest_nodes=1)
    ml.update(model, solver._blocks, mode, normal)
    size = 3 * ml.sizes[0]
    B = np.column_stack([ml.apply(e) for e in np.eye(size)])
    assert np.abs(B - B.T).max() < 1e-12 * np.abs(B).max()
    assert np.linalg.eigvalsh(0.5 * (B + B.T)).min() > 0.0
    A = _level_dense(ml, 0)
    # the spectrum of B A lies in (0, 1] for a V-cycle with convergent smoothers
    eig = np.sort(np.linalg.eigvals(B @ A).real)
    assert eig.min() > 0.0 and eig.max() < 1.0 + 1e-9
    block_diagonal = np.kron(np.eye(size // 3), np.ones((3, 3))) * A
    jacobi = np.linalg.eigvals(np.linalg.solve(block_diagonal, A)).real
    assert eig.max() / eig.min() < 0.5 * jacobi.max() / jacobi.min()


def test_multilevel_pcg_matches_the_sparse_direct_solve():
    """With the multilevel preconditioner, PCG still solves S H S y = S b exactly (some
    particles sticking, some sliding), keeps the constraints at every iterate, and in fewer
    iterations than block Jacobi."""
    model = _jelly(10)
    solver, H, rng = _system(model, 6)
    n = model.num_particles
    mode, normal, S = _filter(n, rng)
    b = rng.standard_normal((n, 3))
    A = (S @ H @ S + sp.identity(3 * n) - S).tocsc()
    expected = spla.spsolve(A, S @ b.ravel()).reshape(-1, 3)
    ml = Multilevel(model, first_edge=2, coarsest_nodes=8)
    ml.update(model, solver._blocks, mode, normal)
    assert ml.num_levels == 3
    y = np.zeros_like(b)
    multilevel = ml.solve(FilteredPCG(model), solver._blocks, solver._diagonal, b, y, mode, normal,
                          1e-12, 0.0, 1000)
    assert 0 < multilevel < 1000
    assert np.abs(y - expected).max() < 1e-9 * np.abs(expected).max()
    assert np.abs(y[:9]).max() == 0.0
    assert np.abs(np.einsum("ij,ij->i", y[9:30], normal[9:30])).max() < 1e-12
    z = np.zeros_like(b)
    jacobi = FilteredPCG(model).solve(solver._blocks, solver._diagonal, b, z, mode, normal, 1e-12, 0.0, 1000,
                                      NO_COARSE_LEVEL)
    assert multilevel < 0.7 * jacobi, (multilevel, jacobi)


def test_nodes_held_by_contact_leave_the_levels_well_posed():
    """A first-level node whose particles all stick has no motion, one whose particles all
    slide on one plane none along its normal: their blocks are singular, and the V-cycle
    must stay finite and PCG exact there."""
    model = _jelly(8)
    solver, H, rng = _system(model, 7)
    n = model.num_particles
    ml = Multilevel(model, first_edge=2, coarsest_nodes=8)
    mode = np.zeros(n, dtype=np.int8)
    normal = np.zeros((n, 3))
    mode[ml.aggregate == 0] = 2
    mode[ml.aggregate == 1] = 1
    normal[ml.aggregate == 1] = [0.0, 1.0, 0.0]
    S = _filter_matrix(mode, normal)
    ml.update(model, solver._blocks, mode, normal)
    assert np.all(np.isfinite(ml.inv_diag)) and np.all(np.isfinite(ml.cholesky))
    b = rng.standard_normal((n, 3))
    A = (S @ H @ S + sp.identity(3 * n) - S).tocsc()
    expected = spla.spsolve(A, S @ b.ravel()).reshape(-1, 3)
    y = np.zeros_like(b)
    iterations = ml.solve(FilteredPCG(model), solver._blocks, solver._diagonal, b, y, mode, normal,
                          1e-12, 0.0, 1000)
    assert 0 < iterations < 1000
    assert np.abs(y - expected).max() < 1e-9 * np.abs(expected).max()
    assert np.abs(y[mode == 2]).max() == 0.0 and np.abs(y[mode == 1, 1]).max() < 1e-12


def _rest_pose_iterations(n, multilevel):
    """PCG iterations to a relative residual of 1e-6 on M + h^2 K + h D at the rest pose of the
    same jelly on an n-lattice (h = 1/60 s), for a smooth right-hand side (gravity's impulse
    and a slow shear, the errors block Jacobi is poor at)."""
    model = _jelly(n)
    solver = ImplicitEuler(model)
    x = model.rest_positions
    rng = np.random.default_rng(n)
    spring_directions(x + 1e-3 * rng.standard_normal(x.shape), model.spring_ends, solver._u0)
    solver._assemble(x, 1 / 60, True)
    b = model.mass[:, None] * np.column_stack([np.sin(x[:, 1]), -9.8 / 60 + 0 * x[:, 0], np.cos(x[:, 2])])
    mode = np.zeros(model.num_particles, dtype=np.int8)
    normal = np.zeros((model.num_particles, 3))
    y = np.zeros_like(b)
    pcg = FilteredPCG(model)
    if not multilevel:
        return pcg.solve(solver._blocks, solver._diagonal, b, y, mode, normal, 1e-6, 0.0, 1000, NO_COARSE_LEVEL)
    ml = Multilevel(model)
    ml.update(model, solver._blocks, mode, normal)
    return ml.solve(pcg, solver._blocks, solver._diagonal, b, y, mode, normal, 1e-6, 0.0, 1000)


def test_multilevel_iterations_stay_bounded_as_the_same_jelly_is_refined():
    """h^2 k / m grows as n^2 on a refined jelly and block Jacobi's iterations about as n
    (31, 62, 93 at n = 10, 20, 30); the V-cycle removes the slow errors at every scale, so
    its count grows only slowly (22, 28, 33): bounds that block Jacobi breaks by n = 20."""
    one = {n: _rest_pose_iterations(n, False) for n in (10, 20, 30)}
    many = {n: _rest_pose_iterations(n, True) for n in (10, 20, 30)}
    assert one[30] > 2.5 * one[10], one                     # the problem it is for
    assert max(many.values()) <= 35 < one[20], (one, many)
    assert many[30] < 1.6 * many[10], many


@pytest.mark.parametrize("preset, start", [("plane", {"body.center": [0.0, 2.0, 0.0]}), ("bowl", {})])
def test_a_run_with_the_multilevel_preconditioner_lands_where_block_jacobi_does(preset, start, monkeypatch):
    """The preconditioner changes how CG gets there, not the steps: a cube of 1000 kg on a
    9^3 lattice pressed onto the plane or dropped into the bowl, solved tightly, ends in the
    same state with block Jacobi and with a two-level V-cycle (27 first-level nodes, 8 on
    the coarsest), after 30 steps with contacts sticking, sliding and changing."""
    monkeypatch.setattr(multilevel, "COARSEST_NODES", 8)
    scene = load_preset(preset).with_values({"body.n": 9, "body.mass": 1000.0 / 729, "body.velocity": [0.0, -3.0, 0.0],
                                             "solver.integrator": "implicit-euler", "solver.dt": 1 / 60, **start})
    ends = {}
    for level in ("multilevel", "off"):
        sim = Simulation.from_scene(scene)
        sim.set_integrator("implicit-euler", newton_tolerance=1e-8, cg_tolerance=1e-10, coarse_level=level)
        contact_steps = 0
        for _ in range(30):
            sim.step(1)
            contact_steps += sim.integrator.last_step["contacts"] > 0
        assert contact_steps >= 5
        if level == "multilevel":
            assert sim.integrator._coarse.sizes == [27, 8]
        ends[level] = sim.state.x
    assert np.abs(ends["multilevel"] - ends["off"]).max() < 1e-6
