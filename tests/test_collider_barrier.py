"""The collider barrier's terms (``core.collider_barrier``): finite-difference checks of the
gradient and Hessian, the rest gap it is built for, and CCD that never lets a step reach a
collider (exact for the plane, the sphere and the bowl)."""
from __future__ import annotations

import numpy as np
import pytest

from softbody_app.core import body_contact_terms as terms
from softbody_app.core import collider_barrier as cb
from softbody_app.core.colliders import Bowl, Plane, Sphere

DHAT = 0.01
PLANE = Plane(point=(0.0, -1.0, 0.0), normal=(0.3, 1.0, -0.2))
SPHERE = Sphere(center=(0.0, -1.0, 0.0), radius=3.0)
BOWL = Bowl(center=(2.0, 7.0, 1.0), radius=7.0)


def _near(collider, rng, count, low=1e-4, high=0.8 * DHAT):
    """count points at gaps in [low, high] from collider's surface (inside a bowl, below its rim)."""
    if collider.kind == "bowl":
        directions = rng.normal(size=(count, 3))
        directions[:, 1] = -np.abs(directions[:, 1]) - 0.3
        directions /= np.linalg.norm(directions, axis=1)[:, None]
        surface = np.asarray(collider.center) + collider.radius * directions
    else:
        surface = collider.closest_point(rng.normal(size=(count, 3)) * 4.0)
    gaps = rng.uniform(low, high, count)
    return surface + gaps[:, None] * collider.normals(surface)


def _terms(collider, x, kappa, x0=None):
    kinds, params = cb._kernels([collider])
    x0 = x if x0 is None else x0
    n = len(x)
    grad = np.zeros_like(x)
    active = np.zeros(n, dtype=np.int64)
    which = np.zeros(n, dtype=np.int64)
    energy, count = cb.barrier_energy(kinds, params, x, x0, DHAT, kappa, grad, True, active, which)
    return energy, grad, count, (kinds, params, active, which)


@pytest.mark.parametrize("collider", [PLANE, SPHERE, BOWL], ids=lambda c: c.kind)
def test_barrier_gradient_matches_finite_differences(collider):
    rng = np.random.default_rng(1)
    x = _near(collider, rng, 6, low=2e-3)
    kappa = rng.uniform(0.5, 2.0, len(x))
    energy, grad, count, _ = _terms(collider, x, kappa)
    assert count == len(x) and np.isfinite(energy) and energy > 0.0
    step = 1e-7
    for i in range(len(x)):
        for k in range(3):
            e = np.zeros_like(x)
            e[i, k] = step
            fd = (_terms(collider, x + e, kappa, x)[0] - _terms(collider, x - e, kappa, x)[0]) / (2 * step)
            assert fd == pytest.approx(grad[i, k], rel=1e-5, abs=1e-9 * np.abs(grad).max())


@pytest.mark.parametrize("collider", [PLANE, BOWL], ids=lambda c: c.kind)
def test_barrier_hessian_is_exact_for_the_plane_and_the_bowl(collider):
    """The plane's block kappa b'' n n^T and the bowl's, with its curvature term, are the
    whole Hessian."""
    rng = np.random.default_rng(2)
    x = _near(collider, rng, 3, low=2e-3)
    kappa = np.ones(len(x))
    _, grad, count, (kinds, params, active, which) = _terms(collider, x, kappa)
    ends = np.zeros((count, 4), dtype=np.int64)
    weights = np.zeros((count, 4))
    blocks = np.zeros((count, 6))
    cb.barrier_blocks(kinds, params, x, x, DHAT, kappa, active, which, count, ends, weights, blocks)
    step = 1e-7
    for j in range(count):
        i = ends[j, 0]
        block = blocks[j][[0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(3, 3)
        for k in range(3):
            e = np.zeros_like(x)
            e[i, k] = step
            fd = (_terms(collider, x + e, kappa, x)[1][i] - _terms(collider, x - e, kappa, x)[1][i]) / (2 * step)
            np.testing.assert_allclose(fd, block[k], rtol=1e-5, atol=1e-6 * np.abs(block).max())


@pytest.mark.parametrize("collider", [SPHERE], ids=lambda c: c.kind)
def test_sphere_barrier_hessian_drops_only_the_negative_curvature_term(collider):
    """Sphere: the exact Hessian is kappa b'' n n^T + kappa b' (I - n n^T) / r; the solver
    drops the second part (negative: b' < 0), keeping the block positive semi-definite."""
    rng = np.random.default_rng(3)
    x = _near(collider, rng, 2, low=2e-3)
    kappa = np.ones(len(x))
    _, grad, count, (kinds, params, active, which) = _terms(collider, x, kappa)
    ends = np.zeros((count, 4), dtype=np.int64)
    blocks = np.zeros((count, 6))
    cb.barrier_blocks(kinds, params, x, x, DHAT, kappa, active, which, count, ends, np.zeros((count, 4)), blocks)
    step = 1e-7
    for j in range(count):
        i = ends[j, 0]
        n = collider.normals(x[i:i + 1])[0]
        r = np.linalg.norm(x[i] - np.asarray(collider.center))
        d = float(collider.signed_distance(x[i:i + 1])[0])
        sign = 1.0 if collider.kind == "sphere" else -1.0
        curvature = sign * terms.barrier_derivative(d, DHAT) * (np.eye(3) - np.outer(n, n)) / r
        expected = blocks[j][[0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(3, 3) + curvature
        for k in range(3):
            e = np.zeros_like(x)
            e[i, k] = step
            fd = (_terms(collider, x + e, kappa, x)[1][i] - _terms(collider, x - e, kappa, x)[1][i]) / (2 * step)
            np.testing.assert_allclose(fd, expected[k], rtol=1e-4, atol=1e-6 * np.abs(expected).max())


def test_barrier_is_zero_beyond_dhat_and_infinite_on_the_surface():
    x = np.array([[0.0, -1.0 + 2 * DHAT, 0.0], [1.0, -1.0 + 0.5 * DHAT, 0.0]])
    flat = Plane(point=(0.0, -1.0, 0.0), normal=(0.0, 1.0, 0.0))
    energy, grad, count, _ = _terms(flat, x, np.ones(2))
    assert count == 1 and np.all(grad[0] == 0.0) and grad[1, 1] < 0.0
    on = x.copy()
    on[1, 1] = -1.0
    assert _terms(flat, on, np.ones(2))[0] == np.inf
    # a pinned particle (kappa 0) has no barrier, wherever it is
    assert _terms(flat, on, np.array([1.0, 0.0]))[0] == 0.0


def test_a_particle_carrying_its_own_weight_rests_rest_gap_above_the_plane():
    """Backward Euler's balance at rest, h^2 m g = -kappa b'(d), holds at d = REST_GAP
    whatever the step: the barrier is a force law of its own (kappa / h^2 fixed)."""
    from softbody_app.core import build_model, load_preset
    model = build_model(load_preset("plane"))
    barrier = cb.ColliderBarrier(model)
    g = float(np.linalg.norm(model.gravity))
    for h in (1e-3, 1 / 60, 0.1):
        kappa = barrier.barrier_stiffness(h)
        force = -kappa * terms.barrier_derivative(cb.REST_GAP, barrier.dhat)
        np.testing.assert_allclose(force, h * h * model.mass * g, rtol=1e-12)


@pytest.mark.parametrize("collider", [PLANE, SPHERE, BOWL], ids=lambda c: c.kind)
def test_ccd_step_closes_at_most_the_fraction_of_every_gap(collider):
    """Steps aimed through the collider: each particle's bound stops it at exactly
    (1 - CCD_FRACTION) of its gap, and on the clipped path no particle ever goes closer."""
    rng = np.random.default_rng(4)
    x = _near(collider, rng, 50, low=1e-5, high=0.5)
    dx = -collider.normals(x) * rng.uniform(0.5, 5.0, len(x))[:, None] + rng.normal(size=x.shape) * 0.3
    kinds, params = cb._kernels([collider])
    gaps = collider.signed_distance(x, x)
    bounds = np.zeros(len(x))
    cb.particle_bounds(kinds, params, x, dx, cb.CCD_FRACTION, np.ones(len(x)), bounds)
    assert np.all(np.isfinite(bounds)) and np.all(bounds > 0.0)
    at_bound = collider.signed_distance(x + bounds[:, None] * dx, x)
    np.testing.assert_allclose(at_bound / gaps, 1.0 - cb.CCD_FRACTION, rtol=1e-6)
    out = np.empty_like(x)
    for alpha in np.linspace(0.0, 2.0 * bounds.max(), 400):
        cb.clipped_step(x, dx, alpha, bounds, out)
        assert np.all(collider.signed_distance(out, x) >= (1.0 - cb.CCD_FRACTION) * gaps * (1 - 1e-9))


def test_ccd_catches_a_step_that_would_jump_over_a_sphere():
    """A step from above the sphere to below it never evaluates a point inside: CCD must
    stop it before the surface all the same."""
    x = np.array([[0.0, 2.5, 0.0]])                 # 0.5 m above the top of SPHERE
    dx = np.array([[0.0, -10.0, 0.0]])              # ends 3.5 m below its bottom
    kinds, params = cb._kernels([SPHERE])
    bounds = np.zeros(1)
    cb.particle_bounds(kinds, params, x, dx, cb.CCD_FRACTION, np.ones(1), bounds)
    assert bounds[0] == pytest.approx(0.9 * 0.5 / 10.0)


def test_ccd_lets_a_particle_leave_the_bowl_over_its_rim():
    """The bowl's shell ends at its rim: a particle thrown up and out is not held back."""
    centre = np.asarray(BOWL.center)
    x = (centre + np.array([0.0, -1.0, 6.0]))[None, :]    # inside, near the rim
    dx = np.array([[0.0, 10.0, 3.0]])                     # leaves the sphere above the rim
    kinds, params = cb._kernels([BOWL])
    bounds = np.zeros(1)
    cb.particle_bounds(kinds, params, x, dx, cb.CCD_FRACTION, np.ones(1), bounds)
    assert bounds[0] == np.inf


# --- the solve with collider_contact="barrier" -------------------------------------------

def _barrier_sim(preset, dt, **values):
    from softbody_app.core import Simulation, load_preset
    scene = load_preset(preset)
    if values:
        scene = scene.with_values(values)
    sim = Simulation.from_scene(scene)
    sim.set_integrator("implicit-euler", collider_contact="barrier")
    sim.dt = dt
    return sim


@pytest.mark.parametrize("preset, speed", [("plane", 30.0), ("sphere", 30.0)])
def test_no_iterate_and_no_step_ends_inside_a_collider(preset, speed):
    """Thrown at the collider, n = 4, 1/60 s: every step ends with every particle outside
    every collider (the barrier is infinite on the surface and the line search's CCD never
    lets an iterate reach it), and the solves converge.  (The bowl preset does not converge
    yet, even dropped from rest: docs/implicit-contact.md, section 8.)"""
    sim = _barrier_sim(preset, 1 / 60, **{"body.n": 4, "body.velocity": [0.0, -speed, 0.0]})
    closest = np.inf
    for _ in range(40):
        sim.step()
        for collider in sim.model.colliders:
            closest = min(closest, float(collider.signed_distance(sim.state.x).min()))
    assert closest > 0.0
    assert sim.integrator.last_step["converged"]


def test_a_resting_cube_sits_within_rest_gap_of_the_plane():
    """The plane preset at rest (12 s at 1/60 s): every bottom particle within REST_GAP of
    the plane (each carries a column, so below its own-weight gap) and none inside."""
    sim = _barrier_sim("plane", 1 / 60)
    sim.advance(12.0)
    gap = sim.model.colliders[0].signed_distance(sim.state.x)
    bottom = gap < sim.model.contact.tolerance
    assert bottom.sum() >= 100                              # the whole face rests
    assert 0.0 < gap[bottom].min() and gap[bottom].max() < cb.REST_GAP
    assert sim.energies()["kinetic"] < 1e-4


def test_collider_contact_must_be_a_known_mechanism():
    from softbody_app.core import build_model, load_preset
    from softbody_app.core.implicit_euler import ImplicitEuler
    with pytest.raises(ValueError, match="collider_contact: must be one of active-set, barrier"):
        ImplicitEuler(build_model(load_preset("plane")), collider_contact="penalty")
