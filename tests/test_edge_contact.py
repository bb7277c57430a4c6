"""Edge-edge contact inside the implicit Euler solve: the mollified barrier against finite
differences in every region of the closest points (both interior, one or both at an end,
near-parallel, parallel), the solver's kernels against the per-pair term, and the edge-edge
CCD against an independent crossing check (roots of the four points' signed volume)."""
from __future__ import annotations

import numpy as np
import pytest

from softbody_app.core import edge_edge_terms as ee
from softbody_app.core.body_ccd import accd_edge_step
from softbody_app.core.pcg import pair_product

DHAT = 0.01
KAPPA = 2.0


def _fd_gradient(f, x, step=1e-7):
    g = np.zeros(x.size)
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = step
        g[i] = (f((x.ravel() + e).reshape(x.shape)) - f((x.ravel() - e).reshape(x.shape))) / (2 * step)
    return g


def _edges(region, rng):
    """(a0, a1, b0, b1) within dhat of each other, their closest points in ``region``."""
    a0, a1 = np.array([-0.5, 0.0, 0.0]), np.array([0.5, 0.0, 0.0])
    if region == "interior":          # crossing over each other
        b0, b1 = np.array([0.1, 0.004, -0.5]), np.array([-0.2, 0.005, 0.5])
    elif region == "one end":         # b passes just beyond a's end a1
        b0, b1 = np.array([0.503, 0.003, -0.5]), np.array([0.504, 0.002, 0.5])
    elif region == "two ends":        # a1 near b0, b going away
        b0 = a1 + np.array([0.003, 0.002, 0.004])
        b1 = b0 + np.array([0.3, 0.5, 0.2])
    else:                             # near-parallel, 1 degree apart, overlapping
        angle = np.radians(1.0)
        direction = np.array([np.cos(angle), 0.0, np.sin(angle)])
        b0, b1 = np.array([0.1, 0.004, 0.0]) - 0.4 * direction, np.array([0.1, 0.004, 0.0]) + 0.4 * direction
    return np.stack([a0, a1, b0, b1]) + 2e-4 * rng.standard_normal((4, 3))


def _eps_x(x4, fraction=ee.MOLLIFIER_FRACTION):
    return fraction * np.sum((x4[1] - x4[0]) ** 2) * np.sum((x4[3] - x4[2]) ** 2)


REGIONS = ["interior", "one end", "two ends", "near-parallel"]


@pytest.mark.parametrize("region", REGIONS)
def test_closest_points_are_the_minimum_over_both_segments(region):
    """Ericson's (s, t) against a brute-force minimum over a fine grid of both segments."""
    x4 = _edges(region, np.random.default_rng(4))
    s, t = ee.closest_parameters(*x4.ravel())
    grid = np.linspace(0.0, 1.0, 2001)
    pa = x4[0] + grid[:, None] * (x4[1] - x4[0])
    pb = x4[2] + grid[:, None] * (x4[3] - x4[2])
    brute = np.linalg.norm(pa[:, None] - pb[None], axis=2).min()
    d = np.linalg.norm((1 - s) * x4[0] + s * x4[1] - (1 - t) * x4[2] - t * x4[3])
    assert d <= brute + 1e-12 and d == pytest.approx(brute, abs=2e-5)  # the grid is 0.5 mm
    expected = {"interior": (True, True), "one end": (False, True), "two ends": (False, False),
                "near-parallel": (True, True)}[region]
    assert ((0 < s < 1), (0 < t < 1)) == expected


@pytest.mark.parametrize("region", REGIONS)
def test_edge_barrier_gradient_and_hessian_match_finite_differences(region):
    x4 = _edges(region, np.random.default_rng(1))
    eps_x = _eps_x(x4)
    value, grad, hess = ee.edge_barrier_term(x4, DHAT, KAPPA, eps_x)
    d = ee.edge_distance_and_derivatives(x4)[0]
    cross2 = ee.cross_and_derivatives(x4)[0]
    assert 0.0 < d < DHAT and value > 0.0
    assert (cross2 < eps_x) == (region == "near-parallel")   # the mollifier acts only there
    f = lambda y: ee.edge_barrier_term(y, DHAT, KAPPA, eps_x)[0]  # noqa: E731
    np.testing.assert_allclose(grad, _fd_gradient(f, x4), rtol=1e-5, atol=1e-6 * np.abs(grad).max())
    fd_hess = np.stack([_fd_gradient(lambda y: ee.edge_barrier_term(y, DHAT, KAPPA, eps_x)[1][i], x4)
                        for i in range(12)])
    np.testing.assert_allclose(hess, fd_hess, rtol=1e-4, atol=1e-5 * np.abs(hess).max())
    # relative positions only: the forces sum to zero (momentum)
    np.testing.assert_allclose(grad.reshape(4, 3).sum(axis=0), 0.0, atol=1e-10 * np.abs(grad).max())
    gn = ee.edge_barrier_hessian_gauss_newton(x4, DHAT, KAPPA, eps_x)
    assert np.linalg.eigvalsh(gn).min() > -1e-9 * np.abs(gn).max()
    if region != "near-parallel":  # the Gauss-Newton part holds the normal curvature
        n = grad / np.linalg.norm(grad)
        assert n @ gn @ n == pytest.approx(n @ hess @ n, rel=0.05)


def test_mollifier_switches_off_the_barrier_of_parallel_edges_continuously():
    """The term goes to zero as two edges at distance 4 mm turn parallel, smoothly (no step
    at eps_x, where e_k reaches 1 with zero slope), and is zero with zero force when
    parallel, where the closest points are not unique."""
    def pair(angle):
        direction = np.array([np.cos(angle), 0.0, np.sin(angle)])
        centre = np.array([0.1, 0.004, 0.0])
        return np.stack([[-0.5, 0, 0], [0.5, 0, 0], centre - 0.4 * direction, centre + 0.4 * direction])

    eps_x = _eps_x(pair(0.0))
    values = [ee.edge_barrier_term(pair(a), DHAT, KAPPA, eps_x)[0] for a in np.radians([0, 0.5, 1, 1.5, 2, 3])]
    full = KAPPA * ee.barrier(0.004, DHAT)
    assert values[0] == 0.0 and np.all(np.diff(values) >= 0) and values[-1] == pytest.approx(full, rel=1e-9)
    critical = np.arcsin(np.sqrt(ee.MOLLIFIER_FRACTION))
    below, above = (ee.edge_barrier_term(pair(critical * f), DHAT, KAPPA, eps_x)[0] for f in (1 - 1e-6, 1 + 1e-6))
    assert below == pytest.approx(above, rel=1e-8)
    x = pair(0.0)
    grad = np.zeros((4, 3))
    count = np.zeros(1, dtype=np.int64)
    energy = ee.edge_barrier_energy(x, np.array([0]), np.array([1]), np.array([[0, 1], [2, 3]]), 1, DHAT,
                                    np.full(4, KAPPA), np.full(2, np.sqrt(eps_x)), grad, True,
                                    np.zeros(2, dtype=np.int64), count)
    assert energy == 0.0 and np.all(grad == 0.0) and count[0] == 0


@pytest.mark.parametrize("region", REGIONS)
def test_edge_kernels_agree_with_the_edge_barrier_term(region):
    """edge_barrier_energy's value and gradient, and edge_barrier_blocks' G^T A G through
    pair_product, equal the per-pair term on a pair embedded in more particles."""
    rng = np.random.default_rng(2)
    x4 = _edges(region, rng)
    x = np.vstack([rng.standard_normal((3, 3)) + 5.0, x4])   # particles 3..6 are the pair
    edges = np.array([[0, 1], [3, 4], [5, 6]])
    rest = x.copy()
    eps_root = np.zeros(3)
    ee.rest_mollifier_thresholds(rest, edges, eps_root)
    eps_x = eps_root[1] * eps_root[2]
    assert eps_x == pytest.approx(_eps_x(x4), rel=1e-12)
    first, second = np.array([1]), np.array([2])
    kappa = np.full(7, KAPPA)
    grad = np.zeros((7, 3))
    active, count = np.zeros(4, dtype=np.int64), np.zeros(1, dtype=np.int64)
    energy = ee.edge_barrier_energy(x, first, second, edges, 1, DHAT, kappa, eps_root, grad, True, active, count)
    value, g, _ = ee.edge_barrier_term(x4, DHAT, KAPPA, eps_x)
    assert energy == pytest.approx(value, rel=1e-12)
    np.testing.assert_allclose(grad[3:].ravel(), g, rtol=1e-9, atol=1e-12 * np.abs(g).max())
    assert count[0] == 1 and np.all(grad[:3] == 0.0)
    ends, weights, blocks = np.zeros((1, 4), dtype=np.int64), np.zeros((1, 4)), np.zeros((1, 6))
    ee.edge_barrier_blocks(x, first, second, edges, active, 1, DHAT, kappa, eps_root, ends, weights, blocks, 0)
    dense = np.zeros((21, 21))
    for j in range(21):
        e = np.zeros((7, 3))
        e.ravel()[j] = 1.0
        out = np.zeros((7, 3))
        pair_product(ends, weights, blocks, e, out)
        dense[:, j] = out.ravel()
    np.testing.assert_allclose(dense[9:, 9:], ee.edge_barrier_hessian_gauss_newton(x4, DHAT, KAPPA, eps_x),
                               rtol=1e-9, atol=1e-9 * np.abs(dense).max())
    assert np.all(dense[:9] == 0.0)


# --- CCD ---------------------------------------------------------------------------------------

def _crossing_times(x, d, upto):
    """Times tau in [0, upto] at which segments x[0]-x[1] and x[2]-x[3], moving as
    x + tau d, intersect: roots of their signed volume (a cubic in tau) where the two
    coplanar segments overlap.  Independent of the solver's distance and CCD."""
    def volume(tau):
        a0, a1, b0, b1 = x + tau * d
        return np.dot(np.cross(a1 - a0, b0 - a0), b1 - a0)

    taus = np.linspace(0.0, 1.0, 4)
    coefficients = np.polyfit(taus, [volume(tau) for tau in taus], 3)
    times = []
    for root in np.roots(coefficients):
        if abs(root.imag) > 1e-9 or not 0.0 <= root.real <= upto:
            continue
        a0, a1, b0, b1 = x + root.real * d
        # a0 + s (a1 - a0) = b0 + t (b1 - b0), in the plane they share
        st, *_ = np.linalg.lstsq(np.stack([a1 - a0, b0 - b1], axis=1), b0 - a0, rcond=None)
        if np.all((st >= 0.0) & (st <= 1.0)):
            times.append(root.real)
    return times


def test_edge_ccd_never_lets_fast_crossing_edges_cross():
    """Random edges thrown through each other at up to 50 m/s over 1/60 s: the full step
    crosses, the step CCD allows never does and keeps a gap."""
    rng = np.random.default_rng(5)
    edges = np.array([[0, 1], [2, 3]])
    crossed = 0
    for _ in range(200):
        a = rng.standard_normal(3)
        a /= np.linalg.norm(a)
        b = np.cross(a, rng.standard_normal(3))
        b /= np.linalg.norm(b)
        normal = np.cross(a, b)
        normal /= np.linalg.norm(normal)
        centre = rng.uniform(-0.1, 0.1, 3)
        height = rng.uniform(0.005, 0.3)
        x = np.stack([-0.5 * a, 0.5 * a, centre + height * normal - 0.5 * b, centre + height * normal + 0.5 * b])
        d = np.zeros_like(x)
        speed = rng.uniform(1.0, 50.0) / 60.0      # m in one step of 1/60 s
        d[2:] = -(height + speed) * normal + 0.05 * rng.standard_normal(3)
        d += 0.02 * rng.standard_normal((4, 3))    # some stretch and spin
        full = _crossing_times(x, d, 1.0)
        crossed += bool(full)
        t = accd_edge_step(x, d, np.array([0]), np.array([1]), edges, 1, 1.0)
        assert not _crossing_times(x, d, t)
        if full:
            assert t < min(full)
        end = x + t * d
        s_, t_ = ee.closest_parameters(*end.ravel())
        gap = np.linalg.norm((1 - s_) * end[0] + s_ * end[1] - (1 - t_) * end[2] - t_ * end[3])
        assert gap > 0.0
    assert crossed > 150  # the test throws most of them through each other


def test_edge_ccd_gives_the_whole_step_to_edges_moving_apart():
    x = np.array([[-0.5, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.1, -0.5], [0.0, 0.1, 0.5]])
    d = np.zeros_like(x)
    d[2:, 1] = 3.0
    assert accd_edge_step(x, d, np.array([0]), np.array([1]), np.array([[0, 1], [2, 3]]), 1, 1.0) == 1.0


# --- the self-contact search's skip ------------------------------------------------------------

def test_self_contact_search_is_skipped_only_where_no_self_pair_can_come_near():
    """A body moved rigidly (any rotation) with a small wobble cannot touch itself within the
    sweep: the search is skipped, and then the full search (forced on) keeps no same-body
    pair either; crumpled or fast-deforming, the search runs."""
    from softbody_app.core import build_model, scene_from_dict
    from softbody_app.core.implicit_body_contacts import BodyContacts, _near_edge_pairs, _near_pairs
    from softbody_app.core.lattice import rotation_matrix

    model = build_model(scene_from_dict({"colliders": [], "bodies": [{"shape": "cube", "n": 5, "size": 2.0}]}))
    contacts = BodyContacts(model)
    assert 0.3 < contacts._self_reach < 0.5          # corner to diagonal: 0.5 m / sqrt(2)
    rng = np.random.default_rng(11)
    rest = model.rest_positions
    skipped = searched = 0
    for trial in range(60):
        rotation = rotation_matrix(rng.standard_normal(3), rng.uniform(0, 360))
        wobble = [0.0, 0.01, 0.05, 0.2][trial % 4]
        x0 = (rest - rest.mean(axis=0)) @ rotation.T + rng.standard_normal(3)
        x0 += wobble * rng.standard_normal(x0.shape)
        x1 = x0 + rng.standard_normal(3) + wobble * rng.standard_normal(x0.shape)
        possible = contacts._self_pairs_possible(x0, x1)
        contacts.broad_phase.self_contact = True
        points, triangles = contacts.broad_phase.candidates(x0, x1, DHAT)
        first, second = contacts.broad_phase.edge_candidates(x0, x1, DHAT)
        body = contacts._body
        kept = _near_pairs(x0, x1, rest, body, points, triangles, contacts.triangles, points.size, DHAT, 2 * DHAT)
        kept_edges = _near_edge_pairs(x0, x1, rest, body, first, second, contacts.edges, first.size, DHAT,
                                      2 * DHAT)
        if not possible:
            skipped += 1
            assert kept == 0 and kept_edges == 0
        else:
            searched += 1
        if wobble == 0.0:
            assert not possible                      # a rigid motion never needs the search
        if wobble == 0.2:
            assert possible
    assert skipped >= 30 and searched >= 15
