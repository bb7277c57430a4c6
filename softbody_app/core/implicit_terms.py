"""Value, gradient and Hessian of the backward Euler incremental potential.

Backward Euler, M (v - v0) = h f(x, v) with x = x0 + h v, is the stationarity
condition of

  E(x) = 1/2 |x - xhat|_M^2 + h^2 sum_s K (l - r)^2 / 2 + h/2 sum_s D (u0 . (dx_a - dx_b))^2

with xhat = x0 + h v0 + h^2 g (gravity folded into the inertia target) and dx = x - x0.
The damper term is the dissipation potential of the seed's damper with its direction
u0 frozen at the step start, which makes the step a minimisation that a line search
can safeguard.  At x = x0 one Newton step on E is exactly Baraff & Witkin's
linearised step (M - h df/dv - h^2 df/dx) dv = h (f0 + h df/dx v0).

The spring Hessian block is K [u u^T + (1 - r/l)(I - u u^T)]; for a compressed spring
(l < r) the transverse part is negative and can make the matrix indefinite.  Clamped
at zero it gives a symmetric positive definite matrix; the exact block gives Newton
its quadratic convergence.  The solver uses the exact one, stopping CG where it meets
negative curvature, and the clamped one only where CG meets it at once (see
``implicit_euler`` and docs/implicit-solver.md).

Each term has a serial kernel and a threaded one (``parallel``): sums are taken over fixed
chunks of particles and springs and per-particle sums gather the incident springs in spring
order, so both give the same bits.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from . import parallel
from .parallel import CHUNK, gather_rows
from .spring_forces import add_to_ends, spring_vector


@njit(inline="always")
def _direction_rows(lo, hi, x, ends, out):
    for s in range(lo, hi):
        dx, dy, dz, _length, inv = spring_vector(x, ends[s, 0], ends[s, 1])
        out[s, 0] = dx * inv
        out[s, 1] = dy * inv
        out[s, 2] = dz * inv


@njit(cache=True, nogil=True)
def _spring_directions(x, ends, out):
    _direction_rows(0, ends.shape[0], x, ends, out)


@njit(cache=True, nogil=True, parallel=True)
def _spring_directions_threaded(x, ends, out):
    springs = ends.shape[0]
    for c in prange((springs + CHUNK - 1) // CHUNK):
        _direction_rows(c * CHUNK, min(springs, c * CHUNK + CHUNK), x, ends, out)


def spring_directions(x, ends, out):
    """Unit vectors (S, 3) from end b to end a (zero for coincident ends), into ``out``."""
    (_spring_directions_threaded if parallel.threaded() else _spring_directions)(x, ends, out)


@njit(inline="always")
def _inertia_rows(lo, hi, x, xhat, mass, grad, with_gradient):
    """sum of m |x - xhat|^2 / 2 over particles [lo, hi); with_gradient: grad = m (x - xhat)."""
    energy = 0.0
    for i in range(lo, hi):
        for c in range(3):
            d = x[i, c] - xhat[i, c]
            energy += 0.5 * mass[i] * d * d
            if with_gradient:
                grad[i, c] = mass[i] * d
    return energy


@njit(inline="always")
def _spring_term(x, x0, ends, rest_length, stiffness, damping, u0, h, s):
    """Spring s's share of E and of its gradient on end a (end b takes minus it)."""
    a = ends[s, 0]
    b = ends[s, 1]
    dx, dy, dz, length, inv = spring_vector(x, a, b)
    stretch = length - rest_length[s]
    h2 = h * h
    ks = h2 * stiffness[s] * stretch * inv
    # damper: relative displacement over the step along the frozen direction
    closing = ((x[a, 0] - x0[a, 0] - x[b, 0] + x0[b, 0]) * u0[s, 0]
               + (x[a, 1] - x0[a, 1] - x[b, 1] + x0[b, 1]) * u0[s, 1]
               + (x[a, 2] - x0[a, 2] - x[b, 2] + x0[b, 2]) * u0[s, 2])
    energy = 0.5 * h2 * stiffness[s] * stretch * stretch + 0.5 * h * damping[s] * closing * closing
    kd = h * damping[s] * closing
    return energy, ks * dx + kd * u0[s, 0], ks * dy + kd * u0[s, 1], ks * dz + kd * u0[s, 2]


@njit(cache=True, nogil=True)
def _potential_and_gradient(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h, grad,
                            with_gradient):
    n = x.shape[0]
    springs = ends.shape[0]
    energy = 0.0
    for c in range((n + CHUNK - 1) // CHUNK):
        energy += _inertia_rows(c * CHUNK, min(n, c * CHUNK + CHUNK), x, xhat, mass, grad, with_gradient)
    for c in range((springs + CHUNK - 1) // CHUNK):
        chunk = 0.0
        for s in range(c * CHUNK, min(springs, c * CHUNK + CHUNK)):
            e, gx, gy, gz = _spring_term(x, x0, ends, rest_length, stiffness, damping, u0, h, s)
            chunk += e
            if with_gradient:
                add_to_ends(grad, ends[s, 0], ends[s, 1], gx, gy, gz)
        energy += chunk
    return energy


@njit(cache=True, nogil=True, parallel=True)
def _potential_and_gradient_threaded(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h,
                                     grad, with_gradient, offsets, spring, sign, per_spring):
    n = x.shape[0]
    springs = ends.shape[0]
    particle_chunks = (n + CHUNK - 1) // CHUNK
    spring_chunks = (springs + CHUNK - 1) // CHUNK
    inertia = np.empty(particle_chunks)
    elastic = np.empty(spring_chunks)
    for c in prange(particle_chunks):
        inertia[c] = _inertia_rows(c * CHUNK, min(n, c * CHUNK + CHUNK), x, xhat, mass, grad, with_gradient)
    for c in prange(spring_chunks):
        chunk = 0.0
        for s in range(c * CHUNK, min(springs, c * CHUNK + CHUNK)):
            e, gx, gy, gz = _spring_term(x, x0, ends, rest_length, stiffness, damping, u0, h, s)
            chunk += e
            if with_gradient:
                per_spring[s, 0] = gx
                per_spring[s, 1] = gy
                per_spring[s, 2] = gz
        elastic[c] = chunk
    if with_gradient:
        for c in prange(particle_chunks):
            gather_rows(c * CHUNK, min(n, c * CHUNK + CHUNK), offsets, spring, sign, per_spring, grad, grad)
    energy = 0.0
    for c in range(particle_chunks):
        energy += inertia[c]
    for c in range(spring_chunks):
        energy += elastic[c]
    return energy


def _potential(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h, grad, with_gradient):
    if not parallel.threaded():
        return _potential_and_gradient(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h,
                                       grad, with_gradient)
    adj = parallel.incidence(ends, x.shape[0])
    return _potential_and_gradient_threaded(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0,
                                            h, grad, with_gradient, adj.offsets, adj.spring, adj.sign,
                                            adj.force)


def potential_and_gradient(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h, grad):
    """E(x) (J s^2 / kg scale: kg m^2) and, in ``grad`` (N, 3), its gradient."""
    return _potential(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h, grad, True)


def potential(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h):
    """E(x) alone, for the line search."""
    return _potential(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h, _NO_GRADIENT, False)


_NO_GRADIENT = np.zeros((0, 3))


@njit(inline="always")
def _spring_block(x, rest_length, stiffness, damping, u0, h, clamp, a, b, s, blocks, share):
    """Write spring s's H_s into ``blocks[s]`` and its share of the diagonal (the clamped
    block) into ``share[s]`` (6 entries each)."""
    d0, d1, d2, length, inv = spring_vector(x, a, b)
    ux, uy, uz = d0 * inv, d1 * inv, d2 * inv
    transverse = 1.0 - rest_length[s] * inv if length > 0.0 else 0.0
    compressed = transverse < 0.0
    if clamp and compressed:
        transverse = 0.0
    ks = h * h * stiffness[s]
    kd = h * damping[s]
    # H_s = ks [u u^T + t (I - u u^T)] + kd w w^T = along u u^T + across I + kd w w^T
    along = ks * (1.0 - transverse)
    across = ks * transverse
    wx, wy, wz = u0[s, 0], u0[s, 1], u0[s, 2]
    h00 = along * ux * ux + kd * wx * wx + across
    h01 = along * ux * uy + kd * wx * wy
    h02 = along * ux * uz + kd * wx * wz
    h11 = along * uy * uy + kd * wy * wy + across
    h12 = along * uy * uz + kd * wy * wz
    h22 = along * uz * uz + kd * wz * wz + across
    blocks[s, 0] = h00
    blocks[s, 1] = h01
    blocks[s, 2] = h02
    blocks[s, 3] = h11
    blocks[s, 4] = h12
    blocks[s, 5] = h22
    if compressed and not clamp:
        # the preconditioner's share: the same block with the transverse term at zero
        h00 = ks * ux * ux + kd * wx * wx
        h01 = ks * ux * uy + kd * wx * wy
        h02 = ks * ux * uz + kd * wx * wz
        h11 = ks * uy * uy + kd * wy * wy
        h12 = ks * uy * uz + kd * wy * wz
        h22 = ks * uz * uz + kd * wz * wz
    share[0] = h00
    share[1] = h01
    share[2] = h02
    share[3] = h11
    share[4] = h12
    share[5] = h22


@njit(inline="always")
def _mass_diagonal(i, mass, diagonal):
    diagonal[i, 0] = mass[i]
    diagonal[i, 1] = 0.0
    diagonal[i, 2] = 0.0
    diagonal[i, 3] = mass[i]
    diagonal[i, 4] = 0.0
    diagonal[i, 5] = mass[i]


@njit(cache=True, nogil=True)
def _spring_hessian_blocks(x, mass, ends, rest_length, stiffness, damping, u0, h, clamp, blocks, diagonal):
    for i in range(mass.shape[0]):
        _mass_diagonal(i, mass, diagonal)
    share = np.empty(6)
    for s in range(ends.shape[0]):
        a = ends[s, 0]
        b = ends[s, 1]
        _spring_block(x, rest_length, stiffness, damping, u0, h, clamp, a, b, s, blocks, share)
        for i in (a, b):
            for k in range(6):
                diagonal[i, k] += share[k]


@njit(cache=True, nogil=True, parallel=True)
def _spring_hessian_blocks_threaded(x, mass, ends, rest_length, stiffness, damping, u0, h, clamp, blocks,
                                    diagonal, offsets, spring, share):
    springs = ends.shape[0]
    for c in prange((springs + CHUNK - 1) // CHUNK):
        for s in range(c * CHUNK, min(springs, c * CHUNK + CHUNK)):
            _spring_block(x, rest_length, stiffness, damping, u0, h, clamp, ends[s, 0], ends[s, 1], s,
                          blocks, share[s])
    n = mass.shape[0]
    for c in prange((n + CHUNK - 1) // CHUNK):
        for i in range(c * CHUNK, min(n, c * CHUNK + CHUNK)):
            _mass_diagonal(i, mass, diagonal)
            for e in range(offsets[i], offsets[i + 1]):
                s = spring[e]
                for k in range(6):
                    diagonal[i, k] += share[s, k]


def spring_hessian_blocks(x, mass, ends, rest_length, stiffness, damping, u0, h, clamp, blocks, diagonal):
    """The Hessian of E as per-spring blocks: H = M + sum_s G_s^T H_s G_s.

    G_s maps positions to the spring's relative displacement x_a - x_b, so spring s
    adds H_s to blocks (a, a) and (b, b) and -H_s to (a, b) and (b, a).  Writes the six
    distinct entries (00, 01, 02, 11, 12, 22) of each symmetric H_s into ``blocks``
    (S, 6) and of each particle's diagonal block m_i I + sum H_s into ``diagonal``
    (N, 6), which the preconditioner inverts.  Stored this way the matrix takes 6
    numbers per spring instead of a sparse matrix's 2 x 9, and its product reads each
    once (``pcg.hessian_product``).

    With ``clamp`` the transverse spring term is clamped at zero (positive definite);
    without it the exact Hessian is written.  ``diagonal`` always takes the clamped
    term: the preconditioner must be positive definite even where the exact Hessian is
    not, or CG's preconditioned residual norm r . P^-1 r can vanish or turn negative
    and stop it after an iteration or two with no progress.
    """
    if not parallel.threaded():
        _spring_hessian_blocks(x, mass, ends, rest_length, stiffness, damping, u0, h, clamp, blocks, diagonal)
        return
    adj = parallel.incidence(ends, x.shape[0])
    _spring_hessian_blocks_threaded(x, mass, ends, rest_length, stiffness, damping, u0, h, clamp, blocks,
                                    diagonal, adj.offsets, adj.spring, adj.share)
