"""Edge-edge contact as a term of the incremental potential (IPC, Li et al. 2020, section 4.3).

Two surface edges (a0, a1) and (b0, b1), of two bodies or of one body sharing no vertex,
are at the distance d = |r|, r = p_a - p_b between their closest points
p_a = (1 - s) a0 + s a1 and p_b = (1 - t) b0 + t b1 (s, t in [0, 1]), so r = sum_k c_k x_k
with the relative-displacement weights c = (1 - s, s, -(1 - t), -t), the same structure as
a point-triangle pair (``body_contact_terms``): gradient c_k (r / d), Gauss-Newton block
G^T A G with one 3x3 block A per pair.

Where two edges are nearly parallel, d is not smooth (the closest points jump along the
edges), so the barrier is multiplied by IPC's mollifier

    e_k(x) = -x^2 / eps_x^2 + 2 x / eps_x  for x < eps_x, else 1,
    x = |(a1 - a0) x (b1 - b0)|^2,  eps_x = 1e-3 |a1 - a0|^2 |b1 - b0|^2 at rest,

which is C^1, zero for parallel edges (their contact is carried by the point-triangle pairs
of the same faces) and 1 once the edges make more than about 1.8 degrees.  The term is

    B(x) = kappa e_k(x) b(d),  b(d) = -(d - dhat)^2 ln(d / dhat)  (d < dhat),

kappa (kg) the mean of the four vertices' barrier coefficients.  Its gradient is exact;
the solver's Hessian is the Gauss-Newton part kappa e_k b''(d) grad d grad d^T, positive
semi-definite (e_k >= 0, b'' > 0 inside dhat); ``edge_barrier_term`` has the exact one for
the finite-difference test.  The term depends on relative positions only (the gradient
sums to zero over the four vertices: momentum is conserved).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .body_contact_terms import barrier, barrier_curvature, barrier_derivative

#: eps_x over the product of the two edges' squared rest lengths (IPC's 1e-3)
MOLLIFIER_FRACTION = 1e-3
#: below this |a x b|^2 / (|a|^2 |b|^2) the edges count as parallel for the closest points
_PARALLEL = 1e-20


@njit(cache=True, nogil=True)
def closest_parameters(a00, a01, a02, a10, a11, a12, b00, b01, b02, b10, b11, b12):
    """(s, t) of the closest points of segments a0-a1 and b0-b1 (Ericson, Real-Time
    Collision Detection, 5.1.9), each in [0, 1]; parallel segments get a closest pair with
    s at an end or t at an end (their distance is then that of an end to the other)."""
    u0, u1, u2 = a10 - a00, a11 - a01, a12 - a02
    v0, v1, v2 = b10 - b00, b11 - b01, b12 - b02
    w0, w1, w2 = a00 - b00, a01 - b01, a02 - b02
    a = u0 * u0 + u1 * u1 + u2 * u2
    e = v0 * v0 + v1 * v1 + v2 * v2
    b = u0 * v0 + u1 * v1 + u2 * v2
    c = u0 * w0 + u1 * w1 + u2 * w2
    f = v0 * w0 + v1 * w1 + v2 * w2
    if a <= 0.0 and e <= 0.0:
        return 0.0, 0.0
    if a <= 0.0:
        return 0.0, min(max(f / e, 0.0), 1.0)
    if e <= 0.0:
        return min(max(-c / a, 0.0), 1.0), 0.0
    denom = a * e - b * b
    s = 0.0
    if denom > _PARALLEL * a * e:
        s = min(max((b * f - c * e) / denom, 0.0), 1.0)
    tnom = b * s + f
    if tnom < 0.0:
        return min(max(-c / a, 0.0), 1.0), 0.0
    if tnom > e:
        return min(max((b - c) / a, 0.0), 1.0), 1.0
    return s, tnom / e


@njit(cache=True, nogil=True)
def edge_pair_vector(x, a0, a1, b0, b1):
    """r = p_a - p_b between the closest points of edges a0-a1, b0-b1 and their (s, t)."""
    s, t = closest_parameters(x[a0, 0], x[a0, 1], x[a0, 2], x[a1, 0], x[a1, 1], x[a1, 2],
                              x[b0, 0], x[b0, 1], x[b0, 2], x[b1, 0], x[b1, 1], x[b1, 2])
    r0 = (1.0 - s) * x[a0, 0] + s * x[a1, 0] - (1.0 - t) * x[b0, 0] - t * x[b1, 0]
    r1 = (1.0 - s) * x[a0, 1] + s * x[a1, 1] - (1.0 - t) * x[b0, 1] - t * x[b1, 1]
    r2 = (1.0 - s) * x[a0, 2] + s * x[a1, 2] - (1.0 - t) * x[b0, 2] - t * x[b1, 2]
    return r0, r1, r2, s, t


@njit(cache=True, nogil=True)
def mollifier(x, eps_x):
    """e_k(x) (dimensionless, in [0, 1]) and its derivative de_k/dx."""
    if x >= eps_x:
        return 1.0, 0.0
    return (2.0 - x / eps_x) * x / eps_x, 2.0 / eps_x - 2.0 * x / (eps_x * eps_x)


@njit(cache=True, nogil=True)
def _cross(x, a0, a1, b0, b1):
    """The edge vectors u = a1 - a0, v = b1 - b0 and n = u x v."""
    u0, u1, u2 = x[a1, 0] - x[a0, 0], x[a1, 1] - x[a0, 1], x[a1, 2] - x[a0, 2]
    v0, v1, v2 = x[b1, 0] - x[b0, 0], x[b1, 1] - x[b0, 1], x[b1, 2] - x[b0, 2]
    return u0, u1, u2, v0, v1, v2, u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0


@njit(cache=True, nogil=True)
def rest_mollifier_thresholds(rest, edges, out):
    """out[e] = sqrt(MOLLIFIER_FRACTION) |edge e at rest|^2, so that eps_x = out[e] out[f]."""
    root = np.sqrt(MOLLIFIER_FRACTION)
    for e in range(edges.shape[0]):
        a, b = edges[e, 0], edges[e, 1]
        out[e] = root * ((rest[b, 0] - rest[a, 0]) ** 2 + (rest[b, 1] - rest[a, 1]) ** 2
                         + (rest[b, 2] - rest[a, 2]) ** 2)


@njit(cache=True, nogil=True)
def edge_barrier_energy(x, first, second, edges, count, dhat, kappa, eps_root, grad, want_grad,
                        active, active_count):
    """Sum of kappa e_k b(d) over candidate edge pairs 0..count (edges[first[i]],
    edges[second[i]]); kappa per particle (kg, the pair's is the mean of its four),
    eps_root per edge (``rest_mollifier_thresholds``).  With ``want_grad`` adds the gradient
    into grad and lists the pairs inside dhat with a non-zero term in ``active`` (their
    count in active_count[0]).  inf if a pair touches."""
    energy = 0.0
    n_active = 0
    for i in range(count):
        ea = first[i]
        eb = second[i]
        a0, a1, b0, b1 = edges[ea, 0], edges[ea, 1], edges[eb, 0], edges[eb, 1]
        r0, r1, r2, s, t = edge_pair_vector(x, a0, a1, b0, b1)
        d = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        if d >= dhat:
            continue
        if d <= 0.0:
            return np.inf
        u0, u1, u2, v0, v1, v2, n0, n1, n2 = _cross(x, a0, a1, b0, b1)
        cross2 = n0 * n0 + n1 * n1 + n2 * n2
        mk, dmk = mollifier(cross2, eps_root[ea] * eps_root[eb])
        if mk <= 0.0:
            continue  # exactly parallel: no term and no gradient (e_k and grad x vanish)
        k = 0.25 * (kappa[a0] + kappa[a1] + kappa[b0] + kappa[b1])
        bd = barrier(d, dhat)
        energy += k * mk * bd
        if want_grad:
            if n_active < active.shape[0]:
                active[n_active] = i
            n_active += 1
            # distance part: k e_k b'(d) r / d on p_a, shared by the weights c
            g = k * mk * barrier_derivative(d, dhat) / d
            g0, g1, g2 = g * r0, g * r1, g * r2
            # mollifier part: k b(d) e_k'(x) grad x, grad_u x = 2 v x n, grad_v x = 2 n x u
            m = 2.0 * k * bd * dmk
            gu0, gu1, gu2 = m * (v1 * n2 - v2 * n1), m * (v2 * n0 - v0 * n2), m * (v0 * n1 - v1 * n0)
            gv0, gv1, gv2 = m * (n1 * u2 - n2 * u1), m * (n2 * u0 - n0 * u2), m * (n0 * u1 - n1 * u0)
            grad[a0, 0] += (1.0 - s) * g0 - gu0
            grad[a0, 1] += (1.0 - s) * g1 - gu1
            grad[a0, 2] += (1.0 - s) * g2 - gu2
            grad[a1, 0] += s * g0 + gu0
            grad[a1, 1] += s * g1 + gu1
            grad[a1, 2] += s * g2 + gu2
            grad[b0, 0] -= (1.0 - t) * g0 + gv0
            grad[b0, 1] -= (1.0 - t) * g1 + gv1
            grad[b0, 2] -= (1.0 - t) * g2 + gv2
            grad[b1, 0] -= t * g0 - gv0
            grad[b1, 1] -= t * g1 - gv1
            grad[b1, 2] -= t * g2 - gv2
    active_count[0] = n_active
    return energy


@njit(cache=True, nogil=True)
def edge_barrier_blocks(x, first, second, edges, active, n_active, dhat, kappa, eps_root,
                        ends, weights, blocks, offset):
    """Gauss-Newton blocks kappa e_k b'' n n^T of the active edge pairs, written from row
    ``offset`` of ends (P, 4), weights (P, 4) (the c_k) and blocks (P, 6)."""
    for j in range(n_active):
        i = active[j]
        ea = first[i]
        eb = second[i]
        a0, a1, b0, b1 = edges[ea, 0], edges[ea, 1], edges[eb, 0], edges[eb, 1]
        r0, r1, r2, s, t = edge_pair_vector(x, a0, a1, b0, b1)
        d = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        _u0, _u1, _u2, _v0, _v1, _v2, n0, n1, n2 = _cross(x, a0, a1, b0, b1)
        mk, _dmk = mollifier(n0 * n0 + n1 * n1 + n2 * n2, eps_root[ea] * eps_root[eb])
        row = offset + j
        ends[row, 0], ends[row, 1], ends[row, 2], ends[row, 3] = a0, a1, b0, b1
        weights[row, 0], weights[row, 1], weights[row, 2], weights[row, 3] = 1.0 - s, s, t - 1.0, -t
        k = 0.25 * (kappa[a0] + kappa[a1] + kappa[b0] + kappa[b1])
        c = k * mk * barrier_curvature(d, dhat) / (d * d) if d > 0.0 else 0.0
        blocks[row, 0] = c * r0 * r0
        blocks[row, 1] = c * r0 * r1
        blocks[row, 2] = c * r0 * r2
        blocks[row, 3] = c * r1 * r1
        blocks[row, 4] = c * r1 * r2
        blocks[row, 5] = c * r2 * r2


# --- the exact term (tests and checks, not the hot path) --------------------------------------

def edge_distance_and_derivatives(x4, tol=1e-12):
    """d, grad d (12,) and the exact grad^2 d (12, 12) of the edge-edge distance,
    x4 = (a0, a1, b0, b1) (4, 3), inside the closest points' region (each of s, t interior
    or at an end).  As for the point-triangle distance: d^2 = min |r(x, s, t)|^2, the
    envelope theorem gives grad d^2 = 2 c (x) r, grad^2 d^2 = f_xx - f_xs f_ss^-1 f_sx over
    the free (interior) parameters."""
    x4 = np.asarray(x4, dtype=float)
    s, t = closest_parameters(*x4.ravel())
    c = np.array([1.0 - s, s, t - 1.0, -t])
    free = []
    if tol < s < 1.0 - tol:
        free.append(np.array([-1.0, 1.0, 0.0, 0.0]))   # dc/ds
    if tol < t < 1.0 - tol:
        free.append(np.array([0.0, 0.0, 1.0, -1.0]))   # dc/dt
    r = c @ x4
    d = float(np.sqrt(r @ r))
    eye = np.eye(3)
    grad_d2 = 2.0 * np.kron(c, r)
    hess_d2 = 2.0 * np.kron(np.outer(c, c), eye)
    if free:
        deltas = np.array(free)
        e = deltas @ x4
        fss = 2.0 * e @ e.T
        fxs = np.stack([2.0 * (np.kron(deltas[j], r) + np.kron(c, e[j])) for j in range(len(free))], axis=1)
        hess_d2 = hess_d2 - fxs @ np.linalg.solve(fss, fxs.T)
    grad_d = grad_d2 / (2.0 * d)
    hess_d = (hess_d2 - 2.0 * np.outer(grad_d, grad_d)) / (2.0 * d)
    return d, grad_d, hess_d


def cross_and_derivatives(x4):
    """x = |u x v|^2 = |u|^2 |v|^2 - (u.v)^2 (u = a1 - a0, v = b1 - b0), its gradient (12,)
    and Hessian (12, 12)."""
    x4 = np.asarray(x4, dtype=float)
    u, v = x4[1] - x4[0], x4[3] - x4[2]
    uu, vv, uv = u @ u, v @ v, u @ v
    eye = np.eye(3)
    gu, gv = 2.0 * vv * u - 2.0 * uv * v, 2.0 * uu * v - 2.0 * uv * u
    huu = 2.0 * vv * eye - 2.0 * np.outer(v, v)
    hvv = 2.0 * uu * eye - 2.0 * np.outer(u, u)
    huv = 4.0 * np.outer(u, v) - 2.0 * np.outer(v, u) - 2.0 * uv * eye
    ju = np.kron(np.array([-1.0, 1.0, 0.0, 0.0])[:, None], eye)  # (12, 3): d(x4)/du^T
    jv = np.kron(np.array([0.0, 0.0, -1.0, 1.0])[:, None], eye)
    grad = ju @ gu + jv @ gv
    hess = ju @ huu @ ju.T + jv @ hvv @ jv.T + ju @ huv @ jv.T + jv @ huv.T @ ju.T
    return uu * vv - uv * uv, grad, hess


def mollifier_derivatives(x, eps_x):
    """e_k, e_k' and e_k'' at x."""
    if x >= eps_x:
        return 1.0, 0.0, 0.0
    return (2.0 - x / eps_x) * x / eps_x, 2.0 / eps_x - 2.0 * x / eps_x ** 2, -2.0 / eps_x ** 2


def edge_barrier_term(x4, dhat, kappa, eps_x):
    """Value, gradient (12,) and exact Hessian (12, 12) of kappa e_k(x) b(d) for one pair."""
    d, gd, hd = edge_distance_and_derivatives(x4)
    x, gx, hx = cross_and_derivatives(x4)
    m, dm, ddm = mollifier_derivatives(x, eps_x)
    b, db, ddb = barrier(d, dhat), barrier_derivative(d, dhat), barrier_curvature(d, dhat)
    value = kappa * m * b
    grad = kappa * (dm * b * gx + m * db * gd)
    hess = kappa * (ddm * b * np.outer(gx, gx) + dm * b * hx
                    + dm * db * (np.outer(gx, gd) + np.outer(gd, gx))
                    + m * ddb * np.outer(gd, gd) + m * db * hd)
    return value, grad, hess


def edge_barrier_hessian_gauss_newton(x4, dhat, kappa, eps_x):
    """The solver's positive semi-definite Hessian kappa e_k b''(d) grad d grad d^T."""
    d, gd, _ = edge_distance_and_derivatives(x4)
    m = mollifier_derivatives(cross_and_derivatives(x4)[0], eps_x)[0]
    return kappa * m * barrier_curvature(d, dhat) * np.outer(gd, gd)
