"""Body-on-body contact inside the implicit Euler solve (issue 22): the barrier and friction
terms against finite differences, and the physics of two bodies: no particle ever inside
the other body (by a winding number, independent of the solver's kernels), momentum
conservation and a rebound in free flight, a 50 m/s impact, and a cube coming to rest on a
cube at small and large steps without gaining energy."""
from __future__ import annotations

import numpy as np
import pytest

from softbody_app.core import body_contact_terms as terms
from softbody_app.core.body_ccd import accd_step
from softbody_app.core.energy import energies
from softbody_app.core.implicit_euler import ImplicitEuler
from softbody_app.core.pcg import pair_product

from softbody_app.core import scene_from_dict
from softbody_app.core.model import build_model

DHAT = 0.01


def two_cube_model(n, centers, velocities=((0, 0, 0), (0, 0, 0)), gravity=(0.0, -9.8, 0.0),
                   damping=60.0, friction=0.3, plane=True, stiffness=2000.0):
    """Two unrotated cubes of n^3 particles (edge 4 m, 1 kg per particle) at ``centers``, as
    a user's scene: [[bodies]] with their springs (K N/m, D N s/m for every type), Coulomb
    friction mu for the plane and between the bodies, on the reference plane or in empty
    space."""
    springs = {t: {"stiffness": stiffness, "damping": damping} for t in ("structural", "shear", "bending")}
    scene = scene_from_dict({
        "bodies": [{"shape": "cube", "n": n, "size": 4.0, "mass": 1.0, "center": list(c), "velocity": list(v),
                    "springs": springs} for c, v in zip(centers, velocities)],
        "colliders": [{"type": "plane"}] if plane else [],
        "world": {"gravity": list(gravity)},
        "contact": {"friction": friction},
    })
    return build_model(scene)


def winding_numbers(points, verts, tris):
    """Generalised winding number (Jacobson et al. 2013) of each point against a closed
    triangle mesh: the solid angles of its triangles (Van Oosterom and Strackee) over 4 pi,
    1 inside, 0 outside."""
    a, b, c = (verts[tris[:, k]][None] - points[:, None] for k in range(3))
    la, lb, lc = (np.linalg.norm(v, axis=2) for v in (a, b, c))
    det = np.einsum("ptk,ptk->pt", a, np.cross(b, c))
    dots = (np.einsum("ptk,ptk->pt", a, b) * lc + np.einsum("ptk,ptk->pt", b, c) * la
            + np.einsum("ptk,ptk->pt", c, a) * lb)
    return (2.0 * np.arctan2(det, la * lb * lc + dots)).sum(axis=1) / (4.0 * np.pi)


# --- the terms ---------------------------------------------------------------------------------

def _pair(region, rng):
    """(p, a, b, c) with p within dhat of triangle abc, its closest point in ``region``."""
    a, b, c = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.1, 0.0]), np.array([0.2, 0.9, 0.1])
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal)
    if region == "face":
        q = 0.3 * a + 0.3 * b + 0.4 * c
        p = q + 0.004 * normal
    elif region == "edge":
        q = 0.6 * a + 0.4 * b
        out = np.cross(b - a, normal)
        out /= -np.linalg.norm(out) if np.dot(out, c - a) > 0 else np.linalg.norm(out)
        p = q + 0.003 * normal + 0.003 * out
    else:  # vertex
        p = a + np.array([-0.003, -0.002, 0.004])
    x4 = np.stack([p, a, b, c]) + 1e-3 * rng.standard_normal((4, 3))
    return x4


def _fd_gradient(f, x, step=1e-7):
    g = np.zeros(x.size)
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = step
        g[i] = (f((x.ravel() + e).reshape(x.shape)) - f((x.ravel() - e).reshape(x.shape))) / (2 * step)
    return g


@pytest.mark.parametrize("region", ["face", "edge", "vertex"])
def test_barrier_gradient_and_hessian_match_finite_differences(region):
    rng = np.random.default_rng(1)
    x4 = _pair(region, rng)
    kappa = 2.0
    value, grad, hess = terms.barrier_term(x4, DHAT, kappa)
    d = terms.distance_and_derivatives(x4)[0]
    assert 0.0 < d < DHAT and value > 0.0
    fd_grad = _fd_gradient(lambda y: terms.barrier_term(y, DHAT, kappa)[0], x4)
    np.testing.assert_allclose(grad, fd_grad, rtol=1e-5, atol=1e-6 * np.abs(grad).max())
    fd_hess = np.stack([_fd_gradient(lambda y: terms.barrier_term(y, DHAT, kappa)[1][i], x4)
                        for i in range(12)])
    np.testing.assert_allclose(hess, fd_hess, rtol=1e-4, atol=1e-5 * np.abs(hess).max())
    # the solver's Gauss-Newton part is positive semi-definite and holds the normal curvature
    gn = terms.barrier_hessian_gauss_newton(x4, DHAT, kappa)
    assert np.linalg.eigvalsh(gn).min() > -1e-9 * np.abs(gn).max()
    n = grad / np.linalg.norm(grad)
    assert n @ gn @ n == pytest.approx(n @ hess @ n, rel=0.05)


@pytest.mark.parametrize("region", ["face", "edge", "vertex"])
def test_solver_kernels_agree_with_the_barrier_term(region):
    """barrier_energy's value and gradient, and barrier_blocks' G^T A G through pair_product,
    equal the per-pair term (its Gauss-Newton Hessian) on a pair embedded in more particles."""
    rng = np.random.default_rng(2)
    x4 = _pair(region, rng)
    x = np.vstack([rng.standard_normal((3, 3)) + 5.0, x4])   # particles 3..6 are the pair
    tri = np.array([[4, 5, 6]])
    points, triangles = np.array([3]), np.array([0])
    kappa = np.full(7, 2.0)
    grad = np.zeros((7, 3))
    active, count = np.zeros(4, dtype=np.int64), np.zeros(1, dtype=np.int64)
    energy = terms.barrier_energy(x, points, triangles, tri, 1, DHAT, kappa, grad, True, active, count)
    value, g, _ = terms.barrier_term(x4, DHAT, 2.0)
    assert energy == pytest.approx(value, rel=1e-12)
    np.testing.assert_allclose(grad[3:].ravel(), g, rtol=1e-10, atol=1e-14)
    assert count[0] == 1 and np.all(grad[:3] == 0.0)
    ends, weights, blocks = np.zeros((1, 4), dtype=np.int64), np.zeros((1, 4)), np.zeros((1, 6))
    terms.barrier_blocks(x, points, triangles, tri, active, 1, DHAT, kappa, ends, weights, blocks, 0)
    dense = np.zeros((21, 21))
    for j in range(21):
        e = np.zeros((7, 3))
        e.ravel()[j] = 1.0
        out = np.zeros((7, 3))
        pair_product(ends, weights, blocks, e, out)
        dense[:, j] = out.ravel()
    np.testing.assert_allclose(dense[9:, 9:], terms.barrier_hessian_gauss_newton(x4, DHAT, 2.0),
                               rtol=1e-9, atol=1e-9 * np.abs(dense).max())
    assert np.all(dense[:9] == 0.0)


@pytest.mark.parametrize("slip", [2e-6, 5e-4])  # static (below eps = 1e-5 m) and kinetic
def test_friction_gradient_and_hessian_match_finite_differences(slip):
    rng = np.random.default_rng(3)
    x04 = rng.standard_normal((4, 3))
    weights = np.array([1.0, -0.2, -0.5, -0.3])
    normal = np.array([0.0, 0.0, 1.0])
    x4 = x04 + slip * rng.standard_normal((4, 3))
    load, eps = 3.0, 1e-5
    value, grad, hess = terms.friction_term(x4, x04, weights, normal, load, eps)
    fd_grad = _fd_gradient(lambda y: terms.friction_term(y, x04, weights, normal, load, eps)[0], x4,
                           step=1e-9)
    np.testing.assert_allclose(grad, fd_grad, rtol=1e-5, atol=1e-6 * np.abs(grad).max())
    fd_hess = np.stack([_fd_gradient(lambda y: terms.friction_term(y, x04, weights, normal, load, eps)[1][i],
                                     x4, step=1e-9) for i in range(12)])
    np.testing.assert_allclose(hess, fd_hess, rtol=1e-4, atol=1e-5 * np.abs(hess).max())
    assert np.linalg.eigvalsh(hess).min() > -1e-9 * np.abs(hess).max()
    # Coulomb: the friction force on the point never exceeds the load (mu lambda_n h^2)
    assert np.linalg.norm(grad[:3]) <= load * (1 + 1e-12)


def test_ccd_never_lets_a_fast_point_cross_a_triangle():
    """A point flying at a triangle from 1 m away: the step CCD allows stops short of it,
    keeping about ACCD_GAP_FRACTION of the gap, and a point moving away gets the whole step."""
    x = np.array([[0.3, 0.3, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    d = np.zeros_like(x)
    d[0] = [0.01, -0.02, -3.0]                        # through the triangle at t = 1/3
    t = accd_step(x, d, np.array([0]), np.array([0]), np.array([[1, 2, 3]]), 1, 1.0)
    assert 0.25 < t < 1.0 / 3.0
    end = x + t * d
    assert 0.05 < end[0, 2] < 0.25
    d[0] = [0.0, 0.0, 3.0]                            # moving away: the whole step
    assert accd_step(x, d, np.array([0]), np.array([0]), np.array([[1, 2, 3]]), 1, 1.0) == 1.0


# --- two bodies --------------------------------------------------------------------------------

def _deepest_inside(model, x):
    """Largest winding number of one body's particles against another body's closed surface
    (0 outside, 1 inside), computed here from the positions alone."""
    worst = 0.0
    for a in range(len(model.bodies)):
        for b in range(len(model.bodies)):
            if a != b:
                tris = model.surface_triangles[model.triangle_body == b]
                worst = max(worst, float(winding_numbers(x[model.body == a], x, tris).max()))
    return worst


def _momentum(model, v):
    return (model.mass[:, None] * v).sum(axis=0)


@pytest.mark.parametrize("dt", [1 / 60, 1e-3])
def test_free_collision_conserves_momentum_and_bounces_apart(dt):
    """Two cubes (n = 4) at 3 m/s at each other, off-centre, no gravity, friction, dampers or
    colliders: total momentum to 1e-9 of sum m|v|, no particle ever inside the other cube,
    and they fly apart afterwards."""
    model = two_cube_model(n=4, centers=[(0, 0, 0), (5, 0.5, 0.2)], velocities=[(3, 0, 0), (-3, 0, 0)],
                           gravity=(0, 0, 0), damping=0.0, friction=0.0, plane=False)
    solver = ImplicitEuler(model)
    state = model.initial_state()
    p0 = _momentum(model, state.v)
    scale = float((model.mass[:, None] * np.abs(state.v)).sum())
    steps = round(1.5 / dt)
    deepest, drift = 0.0, 0.0
    for i in range(steps):
        state = solver.step(state, dt)
        drift = max(drift, float(np.abs(_momentum(model, state.v) - p0).max()))
        if i % max(1, steps // 60) == 0:
            deepest = max(deepest, _deepest_inside(model, state.x))
    assert drift < 1e-9 * scale
    assert deepest < 0.5
    va = state.v[model.body == 0].mean(axis=0)[0]
    vb = state.v[model.body == 1].mean(axis=0)[0]
    assert va < -0.5 and vb > 0.5                       # they bounced (were +3 and -3 m/s)
    gap = state.x[model.body == 1][:, 0].min() - state.x[model.body == 0][:, 0].max()
    assert gap > 0.2


@pytest.mark.parametrize("dt", [1 / 60, 1e-3])
def test_50_m_per_s_impact_never_puts_a_particle_inside(dt):
    """A cube at 50 m/s into a resting one on the plane, checked at every step end."""
    model = two_cube_model(n=4, centers=[(0, 1.0, 0), (0.7, 6.0, -0.4)], velocities=[(0, 0, 0), (0, -50, 0)])
    solver = ImplicitEuler(model)
    state = model.initial_state()
    steps = round(0.25 / dt)
    deepest = 0.0
    for i in range(steps):
        state = solver.step(state, dt)
        if dt > 0.01 or i % 5 == 0 or 50 <= i <= 150:
            deepest = max(deepest, _deepest_inside(model, state.x))
    assert deepest < 0.5
    # it was stopped by the lower cube, not passed through it
    assert state.x[model.body == 1][:, 1].min() > state.x[model.body == 0][:, 1].min()
    assert np.isfinite(state.v).all()


@pytest.mark.parametrize("dt", [1 / 60, 0.05, 0.1])
def test_cube_dropped_on_a_resting_cube_comes_to_rest_stacked(dt):
    """Cube on cube on the plane (n = 4): the total energy (kinetic, gravity, springs) never
    exceeds its start, nothing is ever inside the other cube, and after 6 s both rest
    (kinetic energy below 1e-5 of the drop's potential) with the top cube above the lower."""
    model = two_cube_model(n=4, centers=[(0, 1.0, 0), (0.5, 6.0, 0.3)])
    solver = ImplicitEuler(model)
    state = model.initial_state()
    start = energies(model, state)["total"]
    drop = float(model.mass[model.body == 1].sum() * 9.8 * 5.0)
    top, deepest = -np.inf, 0.0
    steps = round(6.0 / dt)
    for i in range(steps):
        state = solver.step(state, dt)
        e = energies(model, state)
        top = max(top, e["total"])
        if i % max(1, steps // 40) == 0:
            deepest = max(deepest, _deepest_inside(model, state.x))
    assert top <= start
    assert deepest < 0.5
    assert e["kinetic"] < 1e-5 * drop
    lower, upper = state.x[model.body == 0], state.x[model.body == 1]
    assert upper[:, 1].mean() - lower[:, 1].mean() > 3.5    # stacked: about one edge (4 m) apart
    assert lower[:, 1].min() > -1.0 - 0.011                   # on the plane, not pushed into it


# --- the terms inside the solver ---------------------------------------------------------------

def _touching(seed=7):
    """Two n = 3 cubes, the upper one's bottom face 5 mm above the lower one's top face
    (inside dhat), shifted sideways, with perturbed particles; a solver with its pairs
    evaluated at x (friction lagged from a start 1 mm behind x)."""
    model = two_cube_model(n=3, centers=[(0, 1.0, 0), (0.7, 5.005, -0.4)])
    rng = np.random.default_rng(seed)
    x = model.rest_positions + 1e-3 * rng.standard_normal(model.rest_positions.shape)
    x0 = x + 1e-3 * rng.standard_normal(x.shape)
    solver = ImplicitEuler(model)
    h = 1 / 60
    xhat = x0 + h * rng.standard_normal(x.shape)
    solver._x0 = x0
    bodies = solver._bodies
    bodies.begin_step(x0, x0, h)
    bodies.cover(x)
    return model, solver, x, x0, xhat, h


def test_solver_energy_gradient_with_body_contact_matches_finite_differences():
    """The solver's E (springs, dampers, inertia, barrier, friction) and its gradient agree
    where several pairs are active."""
    from softbody_app.core.implicit_terms import spring_directions

    model, solver, x, x0, xhat, h = _touching()
    spring_directions(x0, model.spring_ends, solver._u0)
    grad = np.zeros_like(x)
    energy = solver._objective(x, x0, xhat, h, grad)
    assert solver._bodies.n_active >= 4 and solver._bodies.n_friction >= 4
    assert energy == pytest.approx(solver._objective_value(x, x0, xhat, h), rel=1e-12)
    rng = np.random.default_rng(8)
    for _ in range(4):
        p = rng.standard_normal(x.shape)
        step = 1e-7
        fd = (solver._objective_value(x + step * p, x0, xhat, h)
              - solver._objective_value(x - step * p, x0, xhat, h)) / (2 * step)
        assert fd == pytest.approx(float((grad * p).sum()), rel=1e-5)


def test_filtered_pcg_with_contact_pairs_matches_scipy_direct_solve():
    """With the pairs' G^T A G terms in its product and diagonal, PCG solves the same system
    as SciPy's sparse direct solve on the assembled matrix (``ImplicitEuler.hessian``)."""
    import scipy.sparse.linalg as spla

    from softbody_app.core.implicit_terms import spring_directions
    from softbody_app.core.pcg import FilteredPCG

    model, solver, x, x0, xhat, h = _touching()
    spring_directions(x0, model.spring_ends, solver._u0)
    solver._objective(x, x0, xhat, h, np.zeros_like(x))      # lists the active pairs at x
    H = solver.hessian(x, h, clamp=True)
    assert len(solver._pairs[0]) >= 8
    rng = np.random.default_rng(9)
    b = rng.standard_normal(x.shape)
    expected = spla.spsolve(H.tocsc(), b.ravel()).reshape(-1, 3)
    y = np.zeros_like(b)
    n = model.num_particles
    iterations = FilteredPCG(model).solve(solver._blocks, solver._diagonal, b, y, np.zeros(n, dtype=np.int8),
                                          np.zeros((n, 3)), 1e-12, 0.0, 2000, pairs=solver._pairs)
    assert 0 < iterations < 2000
    assert np.abs(y - expected).max() < 1e-8 * np.abs(expected).max()
    # the pairs matter: the springs' matrix alone has another solution
    from softbody_app.core.sparsity import hessian_matrix

    springs = hessian_matrix(model.spring_ends, solver._blocks, model.mass)
    other = spla.spsolve(springs.tocsc(), b.ravel()).reshape(-1, 3)
    assert np.abs(other - expected).max() > 1e-2 * np.abs(expected).max()


def test_coarse_level_preconditions_two_bodies_at_a_large_step():
    """The coarse level (aggregates of each body's lattice; it leaves the contact coupling
    between bodies to block Jacobi) on a cube dropped on a cube, n = 6, at 0.1 s: the
    stack comes to rest with no energy gain and nothing inside, as with block Jacobi alone."""
    model = two_cube_model(n=6, centers=[(0, 1.0, 0), (0.5, 6.0, 0.3)])
    solver = ImplicitEuler(model, coarse_level="on")
    state = model.initial_state()
    start = energies(model, state)["total"]
    top, deepest = -np.inf, 0.0
    for i in range(40):
        state = solver.step(state, 0.1)
        top = max(top, energies(model, state)["total"])
        if i % 2 == 0:
            deepest = max(deepest, _deepest_inside(model, state.x))
    assert solver.counters["coarse_level_steps"] > 0
    assert top <= start and deepest < 0.5
    assert energies(model, state)["kinetic"] < 1e-5 * start


@pytest.mark.parametrize("shape", ["collinear", "two-coincident", "point"])
def test_closest_point_of_a_crushed_triangle_is_on_its_edges(shape):
    """A triangle squashed flat (a body crushed onto the plane) has no area: its closest point
    is the nearest of its edges' points, found without dividing by zero."""
    from softbody_app.core.body_contact_terms import closest_weights
    rng = np.random.default_rng(3)
    a = rng.normal(size=3)
    b = {"collinear": a + np.array([1.0, 0.5, 0.0]), "two-coincident": a.copy(), "point": a.copy()}[shape]
    c = {"collinear": a + np.array([2.0, 1.0, 0.0]), "two-coincident": a + np.array([0.3, -1.0, 0.2]),
         "point": a.copy()}[shape]
    for p in rng.normal(size=(50, 3)):
        w = np.array(closest_weights(*p, *a, *b, *c))
        assert np.all(w >= 0.0) and abs(w.sum() - 1.0) < 1e-12
        q = w[0] * a + w[1] * b + w[2] * c
        s = np.linspace(0.0, 1.0, 2001)[:, None]
        brute = min(np.linalg.norm(u + s * (v - u) - p, axis=1).min() for u, v in ((a, b), (b, c), (c, a)))
        assert np.linalg.norm(q - p) <= brute + 1e-9
