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
chunks of particles and springs, and per-particle sums run one block of particles per thread,
each particle taking its springs' terms in spring order, so both give the same bits.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from . import parallel
from .parallel import CHUNK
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


_NO_GRADIENT = np.zeros((0, 3))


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
def _potential_threaded(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h):
    """E alone, the serial kernel's chunk sums spread over the threads."""
    n = x.shape[0]
    springs = ends.shape[0]
    particle_chunks = (n + CHUNK - 1) // CHUNK
    spring_chunks = (springs + CHUNK - 1) // CHUNK
    inertia = np.empty(particle_chunks)
    elastic = np.empty(spring_chunks)
    for c in prange(particle_chunks):
        inertia[c] = _inertia_rows(c * CHUNK, min(n, c * CHUNK + CHUNK), x, xhat, mass, _NO_GRADIENT, False)
    for c in prange(spring_chunks):
        chunk = 0.0
        for s in range(c * CHUNK, min(springs, c * CHUNK + CHUNK)):
            chunk += _spring_term(x, x0, ends, rest_length, stiffness, damping, u0, h, s)[0]
        elastic[c] = chunk
    energy = 0.0
    for c in range(particle_chunks):
        energy += inertia[c]
    for c in range(spring_chunks):
        energy += elastic[c]
    return energy


@njit(inline="always")
def _gradient_from_second_end(x, x0, ends, rest_length, stiffness, damping, u0, h, incoming, first, last, grad):
    """grad[b] -= the gradient term of each incoming spring ``incoming[first:last]``."""
    for e in range(first, last):
        s = incoming[e]
        _e, g0, g1, g2 = _spring_term(x, x0, ends, rest_length, stiffness, damping, u0, h, s)
        b = ends[s, 1]
        grad[b, 0] -= g0
        grad[b, 1] -= g1
        grad[b, 2] -= g2


@njit(inline="always")
def _own_gradient(x, x0, ends, rest_length, stiffness, damping, u0, h, first, last, lo, hi, check, grad,
                  spring_energy):
    """Springs [first, last) of a block [lo, hi): energies into ``spring_energy``, gradient
    terms scattered (with ``check`` only to the second ends in the block)."""
    for s in range(first, last):
        e, g0, g1, g2 = _spring_term(x, x0, ends, rest_length, stiffness, damping, u0, h, s)
        spring_energy[s] = e
        a = ends[s, 0]
        b = ends[s, 1]
        grad[a, 0] += g0
        grad[a, 1] += g1
        grad[a, 2] += g2
        if not check or lo <= b < hi:
            grad[b, 0] -= g0
            grad[b, 1] -= g1
            grad[b, 2] -= g2


@njit(cache=True, nogil=True, parallel=True)
def _potential_and_gradient_blocked(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h, grad,
                                    particles, springs, inside, incoming, inbound, later, spring_energy):
    """E and its gradient: the inertia rows per chunk, the springs' gradient one block of
    particles per thread (``parallel.SpringBlocks``, spring order: the serial bits) with each
    spring's energy into ``spring_energy`` (S,), then its chunk sums in the serial order."""
    n = x.shape[0]
    total = ends.shape[0]
    particle_chunks = (n + CHUNK - 1) // CHUNK
    spring_chunks = (total + CHUNK - 1) // CHUNK
    inertia = np.empty(particle_chunks)
    elastic = np.empty(spring_chunks)
    for c in prange(particle_chunks):
        inertia[c] = _inertia_rows(c * CHUNK, min(n, c * CHUNK + CHUNK), x, xhat, mass, grad, True)
    for k in prange(particles.shape[0] - 1):
        lo = particles[k]
        hi = particles[k + 1]
        _gradient_from_second_end(x, x0, ends, rest_length, stiffness, damping, u0, h, incoming,
                                  np.uint64(inbound[k]), np.uint64(later[k]), grad)
        _own_gradient(x, x0, ends, rest_length, stiffness, damping, u0, h, np.uint64(springs[k]),
                      np.uint64(inside[k]), lo, hi, False, grad, spring_energy)
        _own_gradient(x, x0, ends, rest_length, stiffness, damping, u0, h, np.uint64(inside[k]),
                      np.uint64(springs[k + 1]), lo, hi, True, grad, spring_energy)
        _gradient_from_second_end(x, x0, ends, rest_length, stiffness, damping, u0, h, incoming,
                                  np.uint64(later[k]), np.uint64(inbound[k + 1]), grad)
    for c in prange(spring_chunks):
        chunk = 0.0
        for s in range(c * CHUNK, min(total, c * CHUNK + CHUNK)):
            chunk += spring_energy[s]
        elastic[c] = chunk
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
    if not with_gradient:
        return _potential_threaded(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h)
    plan = parallel.spring_blocks(ends, x.shape[0])
    return _potential_and_gradient_blocked(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0,
                                           h, grad, *plan.arrays(), plan.energy)


def potential_and_gradient(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h, grad):
    """E(x) (J s^2 / kg scale: kg m^2) and, in ``grad`` (N, 3), its gradient."""
    return _potential(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h, grad, True)


def potential(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h):
    """E(x) alone, for the line search."""
    return _potential(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h, _NO_GRADIENT, False)


@njit(inline="always")
def _spring_block_entries(x, rest_length, stiffness, damping, u0, h, clamp, a, b, s):
    """Spring s's H_s and its share of the diagonal (the clamped block), 6 entries each."""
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
    block = (h00, h01, h02, h11, h12, h22)
    if compressed and not clamp:
        # the preconditioner's share: the same block with the transverse term at zero
        return block, (ks * ux * ux + kd * wx * wx, ks * ux * uy + kd * wx * wy, ks * ux * uz + kd * wx * wz,
                       ks * uy * uy + kd * wy * wy, ks * uy * uz + kd * wy * wz, ks * uz * uz + kd * wz * wz)
    return block, block


@njit(inline="always")
def _spring_block(x, rest_length, stiffness, damping, u0, h, clamp, a, b, s, blocks, share):
    """Write spring s's H_s into ``blocks[s]`` and its share of the diagonal (the clamped
    block) into ``share[s]`` (6 entries each)."""
    block, part = _spring_block_entries(x, rest_length, stiffness, damping, u0, h, clamp, a, b, s)
    for k in range(6):
        blocks[s, k] = block[k]
        share[k] = part[k]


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


@njit(inline="always")
def _diagonal_from_second_end(x, ends, rest_length, stiffness, damping, u0, h, clamp, incoming, first, last,
                              diagonal):
    """diagonal[b] += the diagonal share of each incoming spring ``incoming[first:last]``."""
    for e in range(first, last):
        s = incoming[e]
        b = ends[s, 1]
        part = _spring_block_entries(x, rest_length, stiffness, damping, u0, h, clamp, ends[s, 0], b, s)[1]
        for k in range(6):
            diagonal[b, k] += part[k]


@njit(inline="always")
def _own_blocks(x, ends, rest_length, stiffness, damping, u0, h, clamp, first, last, lo, hi, check, blocks,
                diagonal):
    """Springs [first, last) of a block [lo, hi): H_s into ``blocks``, diagonal shares added
    (with ``check`` only to the second ends in the block)."""
    for s in range(first, last):
        a = ends[s, 0]
        b = ends[s, 1]
        block, part = _spring_block_entries(x, rest_length, stiffness, damping, u0, h, clamp, a, b, s)
        for j in range(6):
            blocks[s, j] = block[j]
        for j in range(6):
            diagonal[a, j] += part[j]
        if not check or lo <= b < hi:
            for j in range(6):
                diagonal[b, j] += part[j]


@njit(cache=True, nogil=True, parallel=True)
def _spring_hessian_blocks_blocked(x, mass, ends, rest_length, stiffness, damping, u0, h, clamp, blocks,
                                   diagonal, particles, springs, inside, incoming, inbound, later):
    for k in prange(particles.shape[0] - 1):
        lo = particles[k]
        hi = particles[k + 1]
        for i in range(np.uint64(lo), np.uint64(hi)):
            _mass_diagonal(i, mass, diagonal)
        _diagonal_from_second_end(x, ends, rest_length, stiffness, damping, u0, h, clamp, incoming,
                                  np.uint64(inbound[k]), np.uint64(later[k]), diagonal)
        _own_blocks(x, ends, rest_length, stiffness, damping, u0, h, clamp, np.uint64(springs[k]),
                    np.uint64(inside[k]), lo, hi, False, blocks, diagonal)
        _own_blocks(x, ends, rest_length, stiffness, damping, u0, h, clamp, np.uint64(inside[k]),
                    np.uint64(springs[k + 1]), lo, hi, True, blocks, diagonal)
        _diagonal_from_second_end(x, ends, rest_length, stiffness, damping, u0, h, clamp, incoming,
                                  np.uint64(later[k]), np.uint64(inbound[k + 1]), diagonal)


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
    plan = parallel.spring_blocks(ends, x.shape[0])
    _spring_hessian_blocks_blocked(x, mass, ends, rest_length, stiffness, damping, u0, h, clamp, blocks,
                                   diagonal, *plan.arrays())
