"""Filtered preconditioned conjugate gradients on the spring-block Hessian (Baraff & Witkin 1998).

The matrix is H = M + sum_s G_s^T H_s G_s with one symmetric 3x3 block H_s per spring
(``implicit_terms.spring_hessian_blocks``); its product is a pass over the particles
(M p) and one over the springs (each adds H_s (p_a - p_b) to a and takes it from b),
so it reads six numbers per spring and never forms the sparse matrix.

Contact constrains some particles' motion.  The filter S removes the constrained
components: S_i = I for a free particle (mode 0), I - n_i n_i^T for one sliding on a
surface (mode 1, normal motion prescribed) and 0 for one sticking (mode 2); CG then
solves S A S y = S b within the filtered subspace, so the constraints hold exactly at
every iterate.  The preconditioner is block Jacobi: the inverse of each particle's
3x3 diagonal block, filtered on both sides, which is symmetric positive definite on
the subspace and so keeps CG's guarantees.  Where a step is stiff against the masses,
a coarse correction over aggregates of the lattice is added to it (``coarse_level``).
The solver around it, and why: docs/implicit-solver.md, sections 2 and 3.

Each CG iteration's passes (the product, the dot products, the vector updates) have a
threaded twin (``parallel``): the product runs one block of particles per thread, each adding
its springs' terms in spring order, and the sums run over fixed chunks, so the iterates
have the same bits on any thread count.  Those passes are compiled without fast-math for
the same reason.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .coarse_level import coarse_solve
from . import parallel
from .parallel import CHUNK, dot, dot_threaded
from .spring_forces import add_to_ends

# reassociation and fused multiply-adds let the loops vectorise; no-NaN assumptions
# stay off, so a NaN still propagates to the divergence check
_FAST = {"contract", "reassoc", "arcp", "nsz"}

# the passes with a threaded twin say fast-math off explicitly: a callee compiled from
# filtered_pcg would otherwise inherit its fast-math, and the two twins could then
# reassociate their sums differently
_STRICT = False

#: filtered_pcg's last four arguments for block Jacobi alone (no coarse level)
NO_COARSE_LEVEL = (np.zeros(0, dtype=np.int64), np.zeros((0, 0)), np.zeros(0), np.zeros(0))
#: filtered_pcg's pair terms where there are none (``implicit_body_contacts``)
NO_PAIRS = (np.zeros((0, 4), dtype=np.int64), np.zeros((0, 4)), np.zeros((0, 6)))


@njit(inline="always")
def _filtered(i, v0, v1, v2, constrained, normal):
    """Particle i's vector with its constrained components removed (S_i v)."""
    if constrained[i] == 2:
        return 0.0, 0.0, 0.0
    if constrained[i] == 1:
        dot = v0 * normal[i, 0] + v1 * normal[i, 1] + v2 * normal[i, 2]
        return v0 - dot * normal[i, 0], v1 - dot * normal[i, 1], v2 - dot * normal[i, 2]
    return v0, v1, v2


@njit(inline="always")
def _preconditioned(inv_diag, i, r0, r1, r2, constrained, normal):
    """S_i P_i^-1 r_i: particle i's block-Jacobi step, filtered (P_i^-1 as 6 entries)."""
    s0 = inv_diag[i, 0] * r0 + inv_diag[i, 1] * r1 + inv_diag[i, 2] * r2
    s1 = inv_diag[i, 1] * r0 + inv_diag[i, 3] * r1 + inv_diag[i, 4] * r2
    s2 = inv_diag[i, 2] * r0 + inv_diag[i, 4] * r1 + inv_diag[i, 5] * r2
    return _filtered(i, s0, s1, s2, constrained, normal)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _filter(v, constrained, normal):
    for i in range(v.shape[0]):
        v[i, 0], v[i, 1], v[i, 2] = _filtered(i, v[i, 0], v[i, 1], v[i, 2], constrained, normal)


@njit(inline="always")
def _block_times(blocks, ends, p, s):
    """H_s (p_a - p_b) for spring s."""
    a = ends[s, 0]
    b = ends[s, 1]
    d0 = p[a, 0] - p[b, 0]
    d1 = p[a, 1] - p[b, 1]
    d2 = p[a, 2] - p[b, 2]
    f0 = blocks[s, 0] * d0 + blocks[s, 1] * d1 + blocks[s, 2] * d2
    f1 = blocks[s, 1] * d0 + blocks[s, 3] * d1 + blocks[s, 4] * d2
    f2 = blocks[s, 2] * d0 + blocks[s, 4] * d1 + blocks[s, 5] * d2
    return f0, f1, f2


@njit(cache=True, nogil=True, fastmath=_STRICT)
def hessian_product(ends, blocks, mass, p, out):
    """out = H p with H = M + sum_s G_s^T H_s G_s (``blocks`` holds H_s as 6 entries)."""
    for i in range(out.shape[0]):
        m = mass[i]
        out[i, 0] = m * p[i, 0]
        out[i, 1] = m * p[i, 1]
        out[i, 2] = m * p[i, 2]
    for s in range(ends.shape[0]):
        f0, f1, f2 = _block_times(blocks, ends, p, s)
        add_to_ends(out, ends[s, 0], ends[s, 1], f0, f1, f2)


@njit(inline="always")
def _take_from_second_end(blocks, ends, p, incoming, first, last, out):
    """out[b] -= H_s (p_a - p_b) for the incoming springs ``incoming[first:last]``."""
    for e in range(first, last):
        s = incoming[e]
        f0, f1, f2 = _block_times(blocks, ends, p, s)
        b = ends[s, 1]
        out[b, 0] -= f0
        out[b, 1] -= f1
        out[b, 2] -= f2


@njit(inline="always")
def _own_springs(blocks, ends, p, first, last, lo, hi, check, out):
    """Scatter springs [first, last) of a block of particles [lo, hi); with ``check``, only
    to the second ends in the block (without, all of them are)."""
    for s in range(first, last):
        f0, f1, f2 = _block_times(blocks, ends, p, s)
        a = ends[s, 0]
        b = ends[s, 1]
        out[a, 0] += f0
        out[a, 1] += f1
        out[a, 2] += f2
        if not check or lo <= b < hi:
            out[b, 0] -= f0
            out[b, 1] -= f1
            out[b, 2] -= f2


@njit(cache=True, nogil=True, fastmath=_STRICT, parallel=True)
def hessian_product_blocked(ends, blocks, mass, p, out, particles, springs, inside, incoming, inbound, later):
    """``hessian_product`` with one block of particles per thread (``parallel.SpringBlocks``):
    each block starts its rows at M p and adds its springs' terms in spring order (the same
    bits).  Unsigned indices: no negative-index wrap-around per spring."""
    for k in prange(particles.shape[0] - 1):
        lo = particles[k]
        hi = particles[k + 1]
        for i in range(np.uint64(lo), np.uint64(hi)):
            m = mass[i]
            out[i, 0] = m * p[i, 0]
            out[i, 1] = m * p[i, 1]
            out[i, 2] = m * p[i, 2]
        _take_from_second_end(blocks, ends, p, incoming, np.uint64(inbound[k]), np.uint64(later[k]), out)
        _own_springs(blocks, ends, p, np.uint64(springs[k]), np.uint64(inside[k]), lo, hi, False, out)
        _own_springs(blocks, ends, p, np.uint64(inside[k]), np.uint64(springs[k + 1]), lo, hi, True, out)
        _take_from_second_end(blocks, ends, p, incoming, np.uint64(later[k]), np.uint64(inbound[k + 1]), out)


@njit(cache=True, nogil=True, fastmath=_FAST)
def pair_product(pair_ends, pair_weights, pair_blocks, p, out):
    """out += sum_P G_P^T A_P G_P p: contact pairs of four particles (eight for a drawn
    vertex: its lattice cell), G_P p = sum_k c_k p_k (``pair_weights`` c) and A_P their
    symmetric 3x3 block as 6 entries."""
    width = pair_ends.shape[1]  # 4, or 8 for a drawn vertex (its lattice cell)
    for row in range(pair_ends.shape[0]):
        d0 = d1 = d2 = 0.0
        for k in range(width):
            v = pair_ends[row, k]
            c = pair_weights[row, k]
            d0 += c * p[v, 0]
            d1 += c * p[v, 1]
            d2 += c * p[v, 2]
        f0 = pair_blocks[row, 0] * d0 + pair_blocks[row, 1] * d1 + pair_blocks[row, 2] * d2
        f1 = pair_blocks[row, 1] * d0 + pair_blocks[row, 3] * d1 + pair_blocks[row, 4] * d2
        f2 = pair_blocks[row, 2] * d0 + pair_blocks[row, 4] * d1 + pair_blocks[row, 5] * d2
        for k in range(width):
            v = pair_ends[row, k]
            c = pair_weights[row, k]
            out[v, 0] += c * f0
            out[v, 1] += c * f1
            out[v, 2] += c * f2


@njit(cache=True, nogil=True, fastmath=_FAST)
def _precondition(inv_diag, r, out, constrained, normal):
    for i in range(r.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = _preconditioned(inv_diag, i, r[i, 0], r[i, 1], r[i, 2],
                                                          constrained, normal)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _invert_diagonal(diagonal, out):
    """Inverse of each particle's symmetric 3x3 diagonal block (6 entries in, 6 out), by cofactors."""
    for i in range(out.shape[0]):
        a, b, c = diagonal[i, 0], diagonal[i, 1], diagonal[i, 2]
        e, f, j = diagonal[i, 3], diagonal[i, 4], diagonal[i, 5]
        c00 = e * j - f * f
        c01 = f * c - b * j
        c02 = b * f - e * c
        inv_det = 1.0 / (a * c00 + b * c01 + c * c02)
        out[i, 0] = c00 * inv_det
        out[i, 1] = c01 * inv_det
        out[i, 2] = c02 * inv_det
        out[i, 3] = (a * j - c * c) * inv_det
        out[i, 4] = (c * b - a * f) * inv_det
        out[i, 5] = (a * e - b * b) * inv_det


@njit(cache=True, nogil=True, fastmath=_FAST)
def _restrict(r, aggregate, rhs):
    """rhs = Z^T r: the sum of each aggregate's (already filtered) residuals."""
    rhs[:] = 0.0
    for i in range(r.shape[0]):
        g = 3 * aggregate[i]
        rhs[g] += r[i, 0]
        rhs[g + 1] += r[i, 1]
        rhs[g + 2] += r[i, 2]


@njit(cache=True, nogil=True, fastmath=_FAST)
def _coarse_correction(r, aggregate, factor, rhs, solution):
    """Solve the coarse system for residual r; returns r . S Z A_c^-1 Z^T r."""
    _restrict(r, aggregate, rhs)
    return coarse_solve(factor, rhs, solution)


@njit(inline="always")
def _direction_rows(lo, hi, c, s, beta, aggregate, solution, coarse, constrained, normal):
    for i in range(lo, hi):
        s0, s1, s2 = s[i, 0], s[i, 1], s[i, 2]
        if coarse:
            g = 3 * aggregate[i]
            u0, u1, u2 = _filtered(i, solution[g], solution[g + 1], solution[g + 2], constrained, normal)
            s0 += u0
            s1 += u1
            s2 += u2
        c[i, 0] = s0 + beta * c[i, 0]
        c[i, 1] = s1 + beta * c[i, 1]
        c[i, 2] = s2 + beta * c[i, 2]


@njit(cache=True, nogil=True, fastmath=_STRICT)
def _new_direction(c, s, beta, aggregate, solution, coarse, constrained, normal):
    """c = s + S Z u + beta c, with u the coarse solution (left out without a coarse level)."""
    _direction_rows(0, c.shape[0], c, s, beta, aggregate, solution, coarse, constrained, normal)


@njit(cache=True, nogil=True, fastmath=_STRICT, parallel=True)
def _new_direction_threaded(c, s, beta, aggregate, solution, coarse, constrained, normal):
    n = c.shape[0]
    for k in prange((n + CHUNK - 1) // CHUNK):
        _direction_rows(k * CHUNK, min(n, k * CHUNK + CHUNK), c, s, beta, aggregate, solution, coarse,
                        constrained, normal)


# ``dot`` (``parallel``): chunk sums in order, in this thread (np.vdot of large arrays wakes
# OpenBLAS's thread pool, which then spins on the other cores for no gain)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _largest_per_mass(r, inv_mass):
    """max_i |r_i|_inf / m_i."""
    largest = 0.0
    for i in range(r.shape[0]):
        for k in range(3):
            value = abs(r[i, k]) * inv_mass[i]
            if value > largest:
                largest = value
    return largest


@njit(inline="always")
def _filter_dot_rows(lo, hi, q, c, constrained, normal):
    total = 0.0
    for i in range(lo, hi):
        q0, q1, q2 = _filtered(i, q[i, 0], q[i, 1], q[i, 2], constrained, normal)
        q[i, 0] = q0
        q[i, 1] = q1
        q[i, 2] = q2
        total += c[i, 0] * q0 + c[i, 1] * q1 + c[i, 2] * q2
    return total


@njit(cache=True, nogil=True, fastmath=_STRICT)
def _filter_dot(q, c, constrained, normal):
    """Filter q in place and return c . q (one pass; chunk sums in order)."""
    n = q.shape[0]
    total = 0.0
    for k in range((n + CHUNK - 1) // CHUNK):
        total += _filter_dot_rows(k * CHUNK, min(n, k * CHUNK + CHUNK), q, c, constrained, normal)
    return total


@njit(cache=True, nogil=True, fastmath=_STRICT, parallel=True)
def _filter_dot_threaded(q, c, constrained, normal):
    n = q.shape[0]
    count = (n + CHUNK - 1) // CHUNK
    partial = np.empty(count)
    for k in prange(count):
        partial[k] = _filter_dot_rows(k * CHUNK, min(n, k * CHUNK + CHUNK), q, c, constrained, normal)
    total = 0.0
    for k in range(count):
        total += partial[k]
    return total


@njit(inline="always")
def _update_rows(lo, hi, alpha, c, q, y, r, s, inv_diag, inv_mass, constrained, normal):
    """y += alpha c, r -= alpha q, s = S D^-1 r over rows [lo, hi); returns their r . s and
    max |r_i| / m_i."""
    total = 0.0
    largest = 0.0
    for i in range(lo, hi):
        for k in range(3):
            y[i, k] += alpha * c[i, k]
            r[i, k] -= alpha * q[i, k]
            value = abs(r[i, k]) * inv_mass[i]
            if value > largest:
                largest = value
        r0 = r[i, 0]
        r1 = r[i, 1]
        r2 = r[i, 2]
        s0, s1, s2 = _preconditioned(inv_diag, i, r0, r1, r2, constrained, normal)
        s[i, 0] = s0
        s[i, 1] = s1
        s[i, 2] = s2
        total += r0 * s0 + r1 * s1 + r2 * s2
    return total, largest


@njit(cache=True, nogil=True, fastmath=_STRICT)
def _update_precondition(alpha, c, q, y, r, s, inv_diag, inv_mass, constrained, normal, aggregate, rhs, coarse):
    """y += alpha c, r -= alpha q, s = S D^-1 r and, with a ``coarse`` level, rhs = Z^T r;
    returns r . s (chunk sums in order) and max |r_i| / m_i."""
    n = r.shape[0]
    total = 0.0
    largest = 0.0
    for k in range((n + CHUNK - 1) // CHUNK):
        part, top = _update_rows(k * CHUNK, min(n, k * CHUNK + CHUNK), alpha, c, q, y, r, s, inv_diag,
                                 inv_mass, constrained, normal)
        total += part
        if top > largest:
            largest = top
    if coarse:
        _restrict(r, aggregate, rhs)
    return total, largest


@njit(cache=True, nogil=True, fastmath=_STRICT, parallel=True)
def _update_precondition_threaded(alpha, c, q, y, r, s, inv_diag, inv_mass, constrained, normal, aggregate,
                                  rhs, coarse):
    n = r.shape[0]
    count = (n + CHUNK - 1) // CHUNK
    partial = np.empty(count)
    tops = np.empty(count)
    for k in prange(count):
        partial[k], tops[k] = _update_rows(k * CHUNK, min(n, k * CHUNK + CHUNK), alpha, c, q, y, r, s,
                                           inv_diag, inv_mass, constrained, normal)
    total = 0.0
    largest = 0.0
    for k in range(count):
        total += partial[k]
        if tops[k] > largest:
            largest = tops[k]
    if coarse:
        _restrict(r, aggregate, rhs)
    return total, largest


@njit(cache=True, nogil=True, fastmath=_FAST)
def filtered_pcg(ends, blocks, mass, inv_mass, diagonal, inv_diag, b, y, constrained, normal, rtol, atol,
                 max_iterations, aggregate, factor, rhs, solution, work, pair_ends, pair_weights, pair_blocks,
                 particles, springs, inside, incoming, inbound, later, threaded):
    """Solve S H S y = S b for y in the filtered subspace, starting from ``y`` (in place).

    H is the spring-block Hessian (``ends``, ``blocks``, ``mass``) and ``diagonal`` its
    particles' 3x3 diagonal blocks (6 entries each), the block-Jacobi preconditioner.
    With a coarse level, ``aggregate`` maps particles to aggregates, ``factor`` is the
    Cholesky factor of A_c = Z^T S H S Z and ``rhs``, ``solution`` are its work vectors;
    an empty ``factor`` means block Jacobi alone.  ``inv_mass`` (N,) holds 1 / mass,
    ``inv_diag`` (N, 6) and ``work`` (4, N, 3) are buffers (``FilteredPCG`` owns them).
    ``pair_*`` are extra terms of H over four particles each (``pair_product``; body
    contact), whose share of the diagonal is already in ``diagonal``.  With ``threaded``
    the iterations' passes run on numba's threads, the product over the blocks
    ``particles``, ``springs``, ``inside``, ``incoming``, ``inbound``, ``later`` (``parallel.SpringBlocks``);
    the iterates have the same bits either way.

    Stops when the preconditioned residual norm falls below ``rtol`` times that of
    the right-hand side, or when no particle's residual exceeds ``atol`` times its
    mass (in b's units per kg: then the linear solve is as good as the caller needs,
    however small b is).  Returns the number of iterations, negated when CG met a
    direction of non-positive curvature (the matrix is not positive definite there;
    ``y`` then holds the iterate reached before it).
    """
    n = b.shape[0]
    coarse = factor.shape[0] > 0
    _invert_diagonal(diagonal, inv_diag)
    _filter(y, constrained, normal)
    r = work[0]
    q = work[1]
    s = work[2]
    c = work[3]
    # explicit loops, not slice assignments: numba took 2.5 s longer to compile those
    for i in range(n):
        for k in range(3):
            c[i, k] = 0.0
            r[i, k] = b[i, k]  # first S b, for the reference norm
    _filter(r, constrained, normal)
    _precondition(inv_diag, r, s, constrained, normal)
    reference = dot_threaded(r, s) if threaded else dot(r, s)
    if coarse:
        reference += _coarse_correction(r, aggregate, factor, rhs, solution)
    if reference <= 0.0 or _largest_per_mass(r, inv_mass) <= atol:
        y[:] = 0.0
        return 0
    if threaded:
        hessian_product_blocked(ends, blocks, mass, y, q, particles, springs, inside, incoming, inbound, later)
    else:
        hessian_product(ends, blocks, mass, y, q)
    pair_product(pair_ends, pair_weights, pair_blocks, y, q)
    for i in range(n):
        for k in range(3):
            r[i, k] = b[i, k] - q[i, k]
    _filter(r, constrained, normal)
    _precondition(inv_diag, r, s, constrained, normal)
    delta = dot_threaded(r, s) if threaded else dot(r, s)
    if coarse:
        delta += _coarse_correction(r, aggregate, factor, rhs, solution)
    _new_direction(c, s, 0.0, aggregate, solution, coarse, constrained, normal)
    largest = _largest_per_mass(r, inv_mass)
    target = rtol * rtol * reference
    it = 0
    while delta > target and largest > atol and it < max_iterations:
        if threaded:
            hessian_product_blocked(ends, blocks, mass, c, q, particles, springs, inside, incoming, inbound, later)
        else:
            hessian_product(ends, blocks, mass, c, q)
        pair_product(pair_ends, pair_weights, pair_blocks, c, q)
        if threaded:
            curvature = _filter_dot_threaded(q, c, constrained, normal)
        else:
            curvature = _filter_dot(q, c, constrained, normal)
        if curvature <= 0.0:
            return -(it + 1)
        alpha = delta / curvature
        if threaded:
            new_delta, largest = _update_precondition_threaded(alpha, c, q, y, r, s, inv_diag, inv_mass,
                                                               constrained, normal, aggregate, rhs, coarse)
        else:
            new_delta, largest = _update_precondition(alpha, c, q, y, r, s, inv_diag, inv_mass,
                                                      constrained, normal, aggregate, rhs, coarse)
        if coarse:
            new_delta += coarse_solve(factor, rhs, solution)
        beta = new_delta / delta
        delta = new_delta
        if threaded:
            _new_direction_threaded(c, s, beta, aggregate, solution, coarse, constrained, normal)
        else:
            _new_direction(c, s, beta, aggregate, solution, coarse, constrained, normal)
        it += 1
    return it


class FilteredPCG:
    """``filtered_pcg`` with its buffers, allocated once per model."""

    def __init__(self, model):
        n = model.num_particles
        self.model = model
        self.inv_mass = 1.0 / model.mass
        self.inv_diag = np.zeros((n, 6))
        self.work = np.zeros((4, n, 3))

    def solve(self, blocks, diagonal, b, y, constrained, normal, rtol, atol, max_iterations,
              coarse=NO_COARSE_LEVEL, mass=None, pairs=NO_PAIRS):
        """Solve S H S y = S b from ``y`` (in place); ``coarse`` is the coarse level's
        (aggregate, factor, rhs, solution) or NO_COARSE_LEVEL.  ``mass`` (N,), default the
        model's, is H's isotropic diagonal (the grab spring adds h^2 k at its particle).
        ``pairs`` (ends, weights, blocks): H's body-contact terms (``pair_product``).
        Returns what ``filtered_pcg`` returns.  Runs on ``parallel``'s threads."""
        m = self.model
        mass = m.mass if mass is None else mass
        plan = parallel.spring_blocks(m.spring_ends, m.num_particles)
        return filtered_pcg(m.spring_ends, blocks, mass, self.inv_mass, diagonal, self.inv_diag, b, y,
                            constrained, normal, rtol, atol, max_iterations, *coarse, self.work, *pairs,
                            *plan.arrays(), parallel.threaded())
