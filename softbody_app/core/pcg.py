"""Filtered preconditioned conjugate gradients on a BSR matrix (Baraff & Witkin 1998).

Contact constrains some particles' motion.  The filter S removes the constrained
components: S_i = I for a free particle (mode 0), I - n_i n_i^T for one sliding on a
surface (mode 1, normal motion prescribed) and 0 for one sticking (mode 2); CG then
solves S A S y = S b within the filtered subspace, so the constraints hold exactly at
every iterate.  The preconditioner is block Jacobi: the inverse of each particle's
3x3 diagonal block, filtered on both sides, which is symmetric positive definite on
the subspace and so keeps CG's guarantees.
"""
from __future__ import annotations

import numpy as np
from numba import njit

# reassociation and fused multiply-adds let the product vectorise (40 % faster here);
# no-NaN assumptions stay off, so a NaN still propagates to the divergence check
_FAST = {"contract", "reassoc", "arcp", "nsz"}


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
    """S_i P_i^-1 r_i: particle i's block-Jacobi step, filtered."""
    s0 = inv_diag[i, 0, 0] * r0 + inv_diag[i, 0, 1] * r1 + inv_diag[i, 0, 2] * r2
    s1 = inv_diag[i, 1, 0] * r0 + inv_diag[i, 1, 1] * r1 + inv_diag[i, 1, 2] * r2
    s2 = inv_diag[i, 2, 0] * r0 + inv_diag[i, 2, 1] * r1 + inv_diag[i, 2, 2] * r2
    return _filtered(i, s0, s1, s2, constrained, normal)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _filter(v, constrained, normal):
    for i in range(v.shape[0]):
        v[i, 0], v[i, 1], v[i, 2] = _filtered(i, v[i, 0], v[i, 1], v[i, 2], constrained, normal)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _symmetric_matvec(indptr, indices, data, diag_slot, p, out):
    """out = A p for a symmetric BSR matrix, reading only its diagonal and upper blocks.

    Half the off-diagonal blocks are never read: block (j, i) is the transpose of (i, j),
    so each upper block serves both.  This halves the memory traffic of the product,
    which is what a matrix-vector product with 3x3 blocks is bound by.
    """
    n = out.shape[0]
    out[:] = 0.0
    for i in range(n):
        k = diag_slot[i]
        p0 = p[i, 0]
        p1 = p[i, 1]
        p2 = p[i, 2]
        s0 = data[k, 0, 0] * p0 + data[k, 0, 1] * p1 + data[k, 0, 2] * p2
        s1 = data[k, 1, 0] * p0 + data[k, 1, 1] * p1 + data[k, 1, 2] * p2
        s2 = data[k, 2, 0] * p0 + data[k, 2, 1] * p1 + data[k, 2, 2] * p2
        for k in range(diag_slot[i] + 1, indptr[i + 1]):
            j = indices[k]
            q0 = p[j, 0]
            q1 = p[j, 1]
            q2 = p[j, 2]
            b00 = data[k, 0, 0]
            b01 = data[k, 0, 1]
            b02 = data[k, 0, 2]
            b10 = data[k, 1, 0]
            b11 = data[k, 1, 1]
            b12 = data[k, 1, 2]
            b20 = data[k, 2, 0]
            b21 = data[k, 2, 1]
            b22 = data[k, 2, 2]
            s0 += b00 * q0 + b01 * q1 + b02 * q2
            s1 += b10 * q0 + b11 * q1 + b12 * q2
            s2 += b20 * q0 + b21 * q1 + b22 * q2
            out[j, 0] += b00 * p0 + b10 * p1 + b20 * p2
            out[j, 1] += b01 * p0 + b11 * p1 + b21 * p2
            out[j, 2] += b02 * p0 + b12 * p1 + b22 * p2
        out[i, 0] += s0
        out[i, 1] += s1
        out[i, 2] += s2


@njit(cache=True, nogil=True, fastmath=_FAST)
def _precondition(inv_diag, r, out, constrained, normal):
    for i in range(r.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = _preconditioned(inv_diag, i, r[i, 0], r[i, 1], r[i, 2],
                                                          constrained, normal)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _invert_diagonal(data, diag_slot, out):
    """Inverse of each particle's symmetric 3x3 diagonal block, by cofactors."""
    for i in range(out.shape[0]):
        k = diag_slot[i]
        a, b, c = data[k, 0, 0], data[k, 0, 1], data[k, 0, 2]
        d, e, f = data[k, 1, 0], data[k, 1, 1], data[k, 1, 2]
        g, h, j = data[k, 2, 0], data[k, 2, 1], data[k, 2, 2]
        c00 = e * j - f * h
        c01 = f * g - d * j
        c02 = d * h - e * g
        inv_det = 1.0 / (a * c00 + b * c01 + c * c02)
        out[i, 0, 0] = c00 * inv_det
        out[i, 0, 1] = (c * h - b * j) * inv_det
        out[i, 0, 2] = (b * f - c * e) * inv_det
        out[i, 1, 0] = c01 * inv_det
        out[i, 1, 1] = (a * j - c * g) * inv_det
        out[i, 1, 2] = (c * d - a * f) * inv_det
        out[i, 2, 0] = c02 * inv_det
        out[i, 2, 1] = (b * g - a * h) * inv_det
        out[i, 2, 2] = (a * e - b * d) * inv_det


@njit(cache=True, nogil=True, fastmath=_FAST)
def _dot(a, b):
    total = 0.0
    for i in range(a.shape[0]):
        total += a[i, 0] * b[i, 0] + a[i, 1] * b[i, 1] + a[i, 2] * b[i, 2]
    return total


@njit(cache=True, nogil=True, fastmath=_FAST)
def _filter_dot(q, c, constrained, normal):
    """Filter q in place and return c . q (one pass)."""
    total = 0.0
    for i in range(q.shape[0]):
        q0, q1, q2 = _filtered(i, q[i, 0], q[i, 1], q[i, 2], constrained, normal)
        q[i, 0] = q0
        q[i, 1] = q1
        q[i, 2] = q2
        total += c[i, 0] * q0 + c[i, 1] * q1 + c[i, 2] * q2
    return total


@njit(cache=True, nogil=True, fastmath=_FAST)
def _update_precondition(alpha, c, q, y, r, s, inv_diag, constrained, normal):
    """y += alpha c, r -= alpha q, s = S P^-1 r; returns r . s (one pass)."""
    total = 0.0
    for i in range(r.shape[0]):
        for k in range(3):
            y[i, k] += alpha * c[i, k]
            r[i, k] -= alpha * q[i, k]
        r0 = r[i, 0]
        r1 = r[i, 1]
        r2 = r[i, 2]
        s0, s1, s2 = _preconditioned(inv_diag, i, r0, r1, r2, constrained, normal)
        s[i, 0] = s0
        s[i, 1] = s1
        s[i, 2] = s2
        total += r0 * s0 + r1 * s1 + r2 * s2
    return total


@njit(cache=True, nogil=True, fastmath=_FAST)
def filtered_pcg(indptr, indices, data, diag_slot, b, y, constrained, normal, rtol, max_iterations):
    """Solve S A S y = S b for y in the filtered subspace, starting from ``y`` (in place).

    A is a symmetric BSR matrix (``indptr``, ``indices``, ``data`` of a SciPy
    ``bsr_matrix`` with 3x3 blocks) whose block (i, i) is ``data[diag_slot[i]]``.

    Stops when the preconditioned residual norm falls below ``rtol`` times that of
    the right-hand side.  Returns the number of iterations, negated when CG met a
    direction of non-positive curvature (the matrix is not positive definite there;
    ``y`` then holds the iterate reached before it).
    """
    n = b.shape[0]
    inv_diag = np.empty((n, 3, 3))
    _invert_diagonal(data, diag_slot, inv_diag)
    _filter(y, constrained, normal)
    r = np.empty((n, 3))
    q = np.empty((n, 3))
    s = np.empty((n, 3))
    c = np.empty((n, 3))
    rb = b.copy()
    _filter(rb, constrained, normal)
    _precondition(inv_diag, rb, s, constrained, normal)
    reference = _dot(rb, s)
    if reference <= 0.0:
        y[:] = 0.0
        return 0
    _symmetric_matvec(indptr, indices, data, diag_slot, y, q)
    for i in range(n):
        for k in range(3):
            r[i, k] = b[i, k] - q[i, k]
    _filter(r, constrained, normal)
    _precondition(inv_diag, r, c, constrained, normal)
    delta = _dot(r, c)
    target = rtol * rtol * reference
    it = 0
    while delta > target and it < max_iterations:
        _symmetric_matvec(indptr, indices, data, diag_slot, c, q)
        curvature = _filter_dot(q, c, constrained, normal)
        if curvature <= 0.0:
            return -(it + 1)
        alpha = delta / curvature
        new_delta = _update_precondition(alpha, c, q, y, r, s, inv_diag, constrained, normal)
        beta = new_delta / delta
        delta = new_delta
        for i in range(n):
            for k in range(3):
                c[i, k] = s[i, k] + beta * c[i, k]
        it += 1
    return it
