"""Point-triangle contact between bodies as terms of the incremental potential (IPC style).

A particle p of one body and a surface triangle (a, b, c) of another are at the
distance d = |p - q|, q the closest point of the triangle, q = w_a a + w_b b + w_c c
(barycentric weights w, all >= 0).  Two terms of E (``implicit_terms``) act on the pair:

* the **barrier** (Li et al. 2020, "Incremental Potential Contact")
      B(d) = kappa b(d),   b(d) = -(d - dhat)^2 ln(d / dhat)  for d < dhat, else 0,
  with dhat the contact tolerance (m).  It is C^2, zero beyond dhat and infinite at d = 0,
  so that with a line search that never lets an iterate cross a triangle (``accd_step``)
  no particle of one body is ever inside another.  kappa (kg) is a multiple of the
  particle's mass (``implicit_body_contacts.BARRIER_MASS_RATIO``): the barrier then
  balances the inertial term 1/2 m |x - xhat|^2 it has to stop, whatever the step (the
  physical stiffness is kappa / h^2); a stop from a prediction delta m inside ends at
  d ~ kappa dhat^2 / (m delta);
* lagged **friction**: with the normal force, the normal n and the weights w frozen at a
  lag point (the pair's state at the start of the step, then at the last solve),
      D(x) = L f0(|u|),  u = (I - n n^T) sum_k c_k (x_k - x0_k),  L = mu (-kappa b'(d_lag)),
  c = (1, -w_a, -w_b, -w_c) the relative-displacement weights and f0 IPC's C^1 smoothing of
  |u| below eps = eps_v h (static friction as a stiff spring, kinetic beyond it).  L is
  h^2 mu lambda_n: mu times the barrier's normal force -kappa b' / h^2, times h^2, as the
  collider contacts' friction term h mu J_n enters E.

Both depend only on relative positions: their gradients sum to zero over the pair's four
particles (momentum is conserved exactly) and their Hessians are G^T A G with G the 3x12
map x -> sum_k c_k x_k and one symmetric 3x3 block A per pair, which the PCG product
(``pcg.pair_product``) applies like a spring's block.  The barrier's block is the
Gauss-Newton part kappa b''(d) n n^T (b'' > 0 inside dhat): positive semi-definite, which
the solver needs; the exact Hessian adds kappa b'(d) grad^2 d (``barrier_hessian_exact``,
for the finite-difference test).  The friction's block is its exact Hessian, positive
semi-definite by construction of f0.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def closest_weights(p0, p1, p2, a0, a1, a2, b0, b1, b2, c0, c1, c2):
    """Barycentric weights (wa, wb, wc) of the point of triangle abc closest to p
    (Ericson, Real-Time Collision Detection, 5.1.5): each >= 0, summing to 1.  A triangle
    squashed to a segment or a point (a body crushed flat) gets the closest point of its
    edges instead of a division by zero."""
    ab0, ab1, ab2 = b0 - a0, b1 - a1, b2 - a2
    ac0, ac1, ac2 = c0 - a0, c1 - a1, c2 - a2
    ap0, ap1, ap2 = p0 - a0, p1 - a1, p2 - a2
    d1 = ab0 * ap0 + ab1 * ap1 + ab2 * ap2
    d2 = ac0 * ap0 + ac1 * ap1 + ac2 * ap2
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    bp0, bp1, bp2 = p0 - b0, p1 - b1, p2 - b2
    d3 = ab0 * bp0 + ab1 * bp1 + ab2 * bp2
    d4 = ac0 * bp0 + ac1 * bp1 + ac2 * bp2
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0 and d1 - d3 > 0.0:
        v = d1 / (d1 - d3)
        return 1.0 - v, v, 0.0
    cp0, cp1, cp2 = p0 - c0, p1 - c1, p2 - c2
    d5 = ab0 * cp0 + ab1 * cp1 + ab2 * cp2
    d6 = ac0 * cp0 + ac1 * cp1 + ac2 * cp2
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0 and d2 - d6 > 0.0:
        w = d2 / (d2 - d6)
        return 1.0 - w, 0.0, w
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0 and (d4 - d3) + (d5 - d6) > 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return 0.0, 1.0 - w, w
    area = va + vb + vc
    if not area > 0.0:
        return _closest_on_edges(p0, p1, p2, a0, a1, a2, b0, b1, b2, c0, c1, c2)
    v = vb / area
    w = vc / area
    return 1.0 - v - w, v, w


@njit(cache=True, nogil=True)
def _segment_parameter(p0, p1, p2, a0, a1, a2, b0, b1, b2):
    """(s, squared distance) of the point a + s (b - a), s in [0, 1], closest to p."""
    e0, e1, e2 = b0 - a0, b1 - a1, b2 - a2
    length2 = e0 * e0 + e1 * e1 + e2 * e2
    s = 0.0
    if length2 > 0.0:
        s = min(1.0, max(0.0, ((p0 - a0) * e0 + (p1 - a1) * e1 + (p2 - a2) * e2) / length2))
    r0, r1, r2 = p0 - a0 - s * e0, p1 - a1 - s * e1, p2 - a2 - s * e2
    return s, r0 * r0 + r1 * r1 + r2 * r2


@njit(cache=True, nogil=True)
def _closest_on_edges(p0, p1, p2, a0, a1, a2, b0, b1, b2, c0, c1, c2):
    """Weights of the closest point of a degenerate triangle's three edges to p."""
    s, dab = _segment_parameter(p0, p1, p2, a0, a1, a2, b0, b1, b2)
    t, dbc = _segment_parameter(p0, p1, p2, b0, b1, b2, c0, c1, c2)
    u, dca = _segment_parameter(p0, p1, p2, c0, c1, c2, a0, a1, a2)
    if dab <= dbc and dab <= dca:
        return 1.0 - s, s, 0.0
    if dbc <= dca:
        return 0.0, 1.0 - t, t
    return u, 0.0, 1.0 - u


@njit(cache=True, nogil=True)
def pair_vector(x, p, a, b, c):
    """r = p - q (q the closest point of triangle abc) and the weights of q."""
    wa, wb, wc = closest_weights(x[p, 0], x[p, 1], x[p, 2], x[a, 0], x[a, 1], x[a, 2],
                                 x[b, 0], x[b, 1], x[b, 2], x[c, 0], x[c, 1], x[c, 2])
    r0 = x[p, 0] - wa * x[a, 0] - wb * x[b, 0] - wc * x[c, 0]
    r1 = x[p, 1] - wa * x[a, 1] - wb * x[b, 1] - wc * x[c, 1]
    r2 = x[p, 2] - wa * x[a, 2] - wb * x[b, 2] - wc * x[c, 2]
    return r0, r1, r2, wa, wb, wc


@njit(cache=True, nogil=True)
def barrier(d, dhat):
    """b(d) = -(d - dhat)^2 ln(d / dhat) (m^2) for 0 < d < dhat, 0 beyond, inf at d <= 0."""
    if d >= dhat:
        return 0.0
    if d <= 0.0:
        return np.inf
    return -(d - dhat) ** 2 * np.log(d / dhat)


@njit(cache=True, nogil=True)
def barrier_derivative(d, dhat):
    """b'(d) (m), <= 0."""
    if d >= dhat:
        return 0.0
    return -2.0 * (d - dhat) * np.log(d / dhat) - (d - dhat) ** 2 / d


@njit(cache=True, nogil=True)
def barrier_curvature(d, dhat):
    """b''(d) (dimensionless), > 0 inside dhat."""
    if d >= dhat:
        return 0.0
    return -2.0 * np.log(d / dhat) - 4.0 * (d - dhat) / d + (d - dhat) ** 2 / (d * d)


@njit(cache=True, nogil=True)
def friction_f0(y, eps):
    """IPC's smoothed |u| (m): y beyond eps, -y^3/(3 eps^2) + y^2/eps + eps/3 below."""
    if y >= eps:
        return y
    return -y * y * y / (3.0 * eps * eps) + y * y / eps + eps / 3.0


@njit(cache=True, nogil=True)
def friction_f1_over_y(y, eps):
    """f0'(y) / y (1/m): 1/y beyond eps, 2/eps - y/eps^2 below."""
    if y >= eps:
        return 1.0 / y
    return 2.0 / eps - y / (eps * eps)


@njit(cache=True, nogil=True)
def friction_curvature_coefficient(y, eps):
    """(f0''(y) y - f0'(y)) / y^3 (1/m^3): the u u^T coefficient of the friction Hessian."""
    if y <= 0.0:
        return 0.0
    if y >= eps:
        return -1.0 / (y * y * y)
    return -1.0 / (eps * eps * y)


# --- per-pair energy, gradient and Hessian (all candidates; hot path) -------------------------

@njit(cache=True, nogil=True)
def barrier_energy(x, points, triangles, tri, count, dhat, kappa, grad, want_grad, active, active_count):
    """Sum of kappa_p b(d) over candidate pairs 0..count (point points[i], triangle
    tri[triangles[i]]); with ``want_grad`` adds the gradient into grad and lists the pairs
    inside dhat in ``active`` (their count in active_count[0]).  inf if a pair touches."""
    energy = 0.0
    n_active = 0
    for i in range(count):
        p = points[i]
        t = triangles[i]
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        r0, r1, r2, wa, wb, wc = pair_vector(x, p, a, b, c)
        d = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        if d >= dhat:
            continue
        if d <= 0.0:
            return np.inf
        k = kappa[p]
        energy += k * barrier(d, dhat)
        if want_grad:
            if n_active < active.shape[0]:
                active[n_active] = i
            n_active += 1
            s = k * barrier_derivative(d, dhat) / d
            g0, g1, g2 = s * r0, s * r1, s * r2
            grad[p, 0] += g0
            grad[p, 1] += g1
            grad[p, 2] += g2
            grad[a, 0] -= wa * g0
            grad[a, 1] -= wa * g1
            grad[a, 2] -= wa * g2
            grad[b, 0] -= wb * g0
            grad[b, 1] -= wb * g1
            grad[b, 2] -= wb * g2
            grad[c, 0] -= wc * g0
            grad[c, 1] -= wc * g1
            grad[c, 2] -= wc * g2
    active_count[0] = n_active
    return energy


@njit(cache=True, nogil=True)
def barrier_blocks(x, points, triangles, tri, active, n_active, dhat, kappa, ends, weights, blocks, offset):
    """Gauss-Newton Hessian blocks kappa b'' n n^T of the active pairs, written from row
    ``offset`` of ends (P, 4), weights (P, 4) (the c_k) and blocks (P, 6)."""
    for j in range(n_active):
        i = active[j]
        p = points[i]
        t = triangles[i]
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        r0, r1, r2, wa, wb, wc = pair_vector(x, p, a, b, c)
        d = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        row = offset + j
        ends[row, 0], ends[row, 1], ends[row, 2], ends[row, 3] = p, a, b, c
        weights[row, 0], weights[row, 1], weights[row, 2], weights[row, 3] = 1.0, -wa, -wb, -wc
        s = kappa[p] * barrier_curvature(d, dhat) / (d * d) if d > 0.0 else 0.0
        blocks[row, 0] = s * r0 * r0
        blocks[row, 1] = s * r0 * r1
        blocks[row, 2] = s * r0 * r2
        blocks[row, 3] = s * r1 * r1
        blocks[row, 4] = s * r1 * r2
        blocks[row, 5] = s * r2 * r2


@njit(cache=True, nogil=True)
def _tangential_displacement(x, x0, ends, weights, normal, f):
    """u = (I - n n^T) sum_k c_k (x_k - x0_k) of friction pair f."""
    u0 = u1 = u2 = 0.0
    for k in range(4):
        v = ends[f, k]
        c = weights[f, k]
        u0 += c * (x[v, 0] - x0[v, 0])
        u1 += c * (x[v, 1] - x0[v, 1])
        u2 += c * (x[v, 2] - x0[v, 2])
    along = u0 * normal[f, 0] + u1 * normal[f, 1] + u2 * normal[f, 2]
    return u0 - along * normal[f, 0], u1 - along * normal[f, 1], u2 - along * normal[f, 2]


@njit(cache=True, nogil=True)
def friction_energy(x, x0, ends, weights, normal, load, count, eps, grad, want_grad):
    """Sum of L f0(|u|) over the lagged friction pairs (their vertices ``ends``, weights c,
    normals, loads L = h^2 mu lambda_n in kg m); with ``want_grad`` adds the gradient."""
    energy = 0.0
    for f in range(count):
        u0, u1, u2 = _tangential_displacement(x, x0, ends, weights, normal, f)
        y = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        energy += load[f] * friction_f0(y, eps)
        if want_grad:
            s = load[f] * friction_f1_over_y(y, eps)
            for k in range(4):
                v = ends[f, k]
                c = weights[f, k] * s
                grad[v, 0] += c * u0
                grad[v, 1] += c * u1
                grad[v, 2] += c * u2
    return energy


@njit(cache=True, nogil=True)
def friction_blocks(x, x0, ends, weights, normal, load, count, eps, blocks, offset):
    """Exact (positive semi-definite) friction Hessian blocks
    L [(f1/y) (I - n n^T) + ((f1' y - f1)/y^3) u u^T], from row ``offset`` of blocks."""
    for f in range(count):
        u0, u1, u2 = _tangential_displacement(x, x0, ends, weights, normal, f)
        y = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        a = load[f] * friction_f1_over_y(y, eps)
        b = load[f] * friction_curvature_coefficient(y, eps)
        n0, n1, n2 = normal[f, 0], normal[f, 1], normal[f, 2]
        row = offset + f
        blocks[row, 0] = a * (1.0 - n0 * n0) + b * u0 * u0
        blocks[row, 1] = a * (-n0 * n1) + b * u0 * u1
        blocks[row, 2] = a * (-n0 * n2) + b * u0 * u2
        blocks[row, 3] = a * (1.0 - n1 * n1) + b * u1 * u1
        blocks[row, 4] = a * (-n1 * n2) + b * u1 * u2
        blocks[row, 5] = a * (1.0 - n2 * n2) + b * u2 * u2


@njit(cache=True, nogil=True)
def add_pair_diagonal(ends, weights, blocks, count, diagonal):
    """Each pair's share c_k^2 A of its vertices' diagonal blocks (the preconditioner's); a
    pair has as many particles as ``ends`` has columns (4, or 8 for a drawn vertex)."""
    for row in range(count):
        for k in range(ends.shape[1]):
            v = ends[row, k]
            c2 = weights[row, k] * weights[row, k]
            for e in range(6):
                diagonal[v, e] += c2 * blocks[row, e]


# --- the exact barrier Hessian (tests and checks, not the hot path) ---------------------------

def _region_parameters(w, tol=1e-12):
    """The free parameters of the closest point in its region: (c0 (4,), deltas (m, 4))
    with c = c0 + sum_j s_j delta_j the relative-displacement weights r = sum_k c_k x_k."""
    support = [k for k in range(3) if w[k] > tol]
    c0 = np.zeros(4)
    c0[0] = 1.0
    base = support[0]
    c0[1 + base] = -1.0  # q = x_base + sum_j s_j (x_j - x_base)
    deltas = []
    for k in support[1:]:
        delta = np.zeros(4)
        delta[1 + base] = 1.0
        delta[1 + k] = -1.0
        deltas.append(delta)
    s = np.array([w[k] for k in support[1:]])
    return c0, np.array(deltas).reshape(-1, 4), s


def distance_and_derivatives(x4):
    """d, grad d (12,) and the exact grad^2 d (12, 12) of the point-triangle distance,
    x4 = (p, a, b, c) (4, 3), inside the closest point's region (vertex, edge or face).

    d^2 = min_s |r(x, s)|^2 with r = sum_k c_k(s) x_k; by the envelope theorem
    grad d^2 = 2 c (x) r and grad^2 d^2 = f_xx - f_xs f_ss^-1 f_sx (s the region's free
    barycentric parameters)."""
    x4 = np.asarray(x4, dtype=float)
    w = np.array(closest_weights(*x4.ravel()))
    c0, deltas, s = _region_parameters(w)
    c = c0 + s @ deltas if len(s) else c0
    r = c @ x4
    d2 = float(r @ r)
    d = np.sqrt(d2)
    eye = np.eye(3)
    grad_d2 = 2.0 * np.kron(c, r)
    fxx = 2.0 * np.kron(np.outer(c, c), eye)
    hess_d2 = fxx
    if len(s):
        e = deltas @ x4                 # (m, 3): dr/ds_j
        fss = 2.0 * e @ e.T
        fxs = np.zeros((12, len(s)))
        for j in range(len(s)):
            fxs[:, j] = 2.0 * (np.kron(deltas[j], r) + np.kron(c, e[j]))
        hess_d2 = fxx - fxs @ np.linalg.solve(fss, fxs.T)
    grad_d = grad_d2 / (2.0 * d)
    hess_d = (hess_d2 - 2.0 * np.outer(grad_d, grad_d)) / (2.0 * d)
    return d, grad_d, hess_d


def barrier_term(x4, dhat, kappa):
    """Value, gradient (12,) and exact Hessian (12, 12) of kappa b(d) for one pair."""
    d, g, H = distance_and_derivatives(x4)
    value = kappa * barrier(d, dhat)
    grad = kappa * barrier_derivative(d, dhat) * g
    hess = kappa * (barrier_curvature(d, dhat) * np.outer(g, g) + barrier_derivative(d, dhat) * H)
    return value, grad, hess


def barrier_hessian_gauss_newton(x4, dhat, kappa):
    """The solver's positive semi-definite barrier Hessian kappa b''(d) grad d grad d^T."""
    d, g, _ = distance_and_derivatives(x4)
    return kappa * barrier_curvature(d, dhat) * np.outer(g, g)


def friction_term(x4, x04, weights, normal, load, eps):
    """Value, gradient (12,) and Hessian (12, 12) of L f0(|u|) for one lagged pair."""
    c = np.asarray(weights, dtype=float)
    n = np.asarray(normal, dtype=float)
    projector = np.eye(3) - np.outer(n, n)
    u = projector @ (c @ (np.asarray(x4) - np.asarray(x04)))
    y = float(np.linalg.norm(u))
    value = load * friction_f0(y, eps)
    grad = load * friction_f1_over_y(y, eps) * np.kron(c, u)
    block = load * (friction_f1_over_y(y, eps) * projector
                    + friction_curvature_coefficient(y, eps) * np.outer(u, u))
    hess = np.kron(np.outer(c, c), block)
    return value, grad, hess
