"""A multilevel preconditioner for the implicit solve: the coarse level, applied recursively.

The two-level preconditioner (``coarse_level``) solves its coarse system exactly by a
banded factor, whose cost grows so fast with the number of aggregates that the aggregates
must stay large (about n / 6 particles a side), and CG then still meets the error inside
them.  Here the first coarse level has small aggregates (``FIRST_EDGE`` particles a side),
and its system A_1 = Z_1^T S H S Z_1 is not factorised but preconditioned in turn: blocks
of 2^3 of its nodes form the next level, A_{l+1} = Z^T A_l Z (Galerkin), down to a few
nodes, whose system is factorised densely.  One symmetric V-cycle (block Gauss-Seidel
forward before the coarser correction, backward after it) stands for A_1^-1, so that

    P^-1 = S D^-1 S + S Z_1 B_1 Z_1^T S,   B_1 = V-cycle on A_1,

is symmetric positive definite on the filtered subspace (a V-cycle with mutually adjoint
smoothers that converge on an SPD matrix is SPD) and CG keeps its guarantees.  The coarse
matrices are kept as 3x3 blocks in compressed rows whose pattern is fixed per model, so
each step only refills values.  The levels are rebuilt whenever the contact filter
changes (small aggregates built for another contact set are a poor match), and CG stops
on the block-Jacobi part of its preconditioned residual, as block Jacobi does.  It is
opt-in (``coarse_level = "multilevel"``): on the perf bench's landings it cuts CG
iterations but not the time of a step.  Why, and what it measured:
docs/implicit-solver.md, "The multilevel preconditioner".
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .coarse_level import filter_matrix
from .pcg import NO_PAIRS, _filter, _filter_dot, _invert_diagonal, _largest_per_mass, _new_direction, \
    _precondition, _update_precondition, dot, hessian_product, pair_product

#: particles per edge of the first level's aggregates; each coarser level joins 2^3 nodes
FIRST_EDGE = 3
#: the coarsest level has at most this many nodes (3 unknowns each) and is factorised densely
COARSEST_NODES = 64
#: Gauss-Seidel sweeps before (forward) and after (backward) each coarser correction
SWEEPS = 1
#: a coarse diagonal block is inverted with this shift, relative to the level's largest
#: diagonal entry: a node whose particles all stick (or slide on one plane) has no motion
#: there, and its right-hand side there is zero, so the shift only keeps the inverse finite
_SHIFT = 1e-10


def _pattern(rows, cols, size):
    """Compressed-row pattern (indptr, indices, diagonal positions) of the blocks (rows, cols),
    and each pair's position in it."""
    key = np.unique(np.concatenate([rows * size + cols, np.arange(size) * (size + 1)]))
    r, c = key // size, key % size
    indptr = np.searchsorted(r, np.arange(size + 1)).astype(np.int64)
    diagonal = np.searchsorted(key, np.arange(size) * (size + 1)).astype(np.int64)
    return indptr, c.astype(np.int64), diagonal, np.searchsorted(key, rows * size + cols).astype(np.int64)


def _coarsen(coords, body, edge):
    """Nodes of the next level: blocks of edge^3 lattice points of each body; returns each
    point's node, the nodes' lattice coordinates and bodies."""
    block = coords // edge
    key = np.column_stack([body, block])
    nodes, parent = np.unique(key, axis=0, return_inverse=True)
    return parent.reshape(-1).astype(np.int64), nodes[:, 1:], nodes[:, 0]


class Multilevel:
    """The hierarchy of one model's lattices and, after ``update``, its coarse matrices."""

    def __init__(self, model, first_edge: int | None = None, coarsest_nodes: int | None = None):
        first_edge = FIRST_EDGE if first_edge is None else first_edge
        coarsest_nodes = COARSEST_NODES if coarsest_nodes is None else coarsest_nodes
        coords = np.concatenate([info.lattice for info in model.bodies]).astype(np.int64)
        body = np.concatenate([np.full(info.stop - info.start, b) for b, info in enumerate(model.bodies)])
        self.aggregate, coords, body = _coarsen(coords, body, first_edge)
        ends = model.spring_ends
        ga, gb = self.aggregate[ends[:, 0]], self.aggregate[ends[:, 1]]
        sizes, parents, patterns = [], [], []
        rows = np.concatenate([ga, gb, ga, gb])
        cols = np.concatenate([gb, ga, ga, gb])
        while True:
            size = len(coords)
            patterns.append(_pattern(rows, cols, size))
            sizes.append(size)
            if size <= coarsest_nodes:
                break
            parent, next_coords, next_body = _coarsen(coords, body, 2)
            if len(next_coords) == size:
                break  # nothing left to join
            parents.append(parent)
            indptr, indices = patterns[-1][0], patterns[-1][1]
            row_of = np.repeat(np.arange(size), np.diff(indptr))
            rows, cols = parent[row_of], parent[indices]
            coords, body = next_coords, next_body
        self.num_levels = len(sizes)
        offset = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        nnz = [len(p[1]) for p in patterns]
        nnz_offset = np.concatenate([[0], np.cumsum(nnz)]).astype(np.int64)
        self.node_offset, self.nnz_offset = offset, nnz_offset
        # one global numbering: row pointers and columns into the concatenated levels
        self.indptr = np.concatenate([p[0][:-1] + nnz_offset[l] for l, p in enumerate(patterns)]
                                     + [[nnz_offset[-1]]]).astype(np.int64)
        self.indices = np.concatenate([p[1] + offset[l] for l, p in enumerate(patterns)]).astype(np.int64)
        self.diagonal = np.concatenate([p[2] + nnz_offset[l] for l, p in enumerate(patterns)]).astype(np.int64)
        # each spring's four blocks (a a, b b, a b, b a) on the first level
        s = len(ends)
        slots = patterns[0][3]
        self.spring_slots = np.column_stack([slots[2 * s:3 * s], slots[3 * s:], slots[:s], slots[s:2 * s]])
        # each entry of level l's matrix goes to this entry of level l + 1's (Galerkin sum)
        self.coarse_slot = np.full(nnz_offset[-1], -1, dtype=np.int64)
        for l in range(self.num_levels - 1):
            self.coarse_slot[nnz_offset[l]:nnz_offset[l + 1]] = patterns[l + 1][3] + nnz_offset[l + 1]
        self.parent = np.full(offset[-1], -1, dtype=np.int64)
        for l, p in enumerate(parents):
            self.parent[offset[l]:offset[l + 1]] = p + offset[l + 1]
        self.values = np.zeros((nnz_offset[-1], 9))
        self.inv_diag = np.zeros((offset[-1], 9))
        coarsest = 3 * sizes[-1]
        self.cholesky = np.zeros((coarsest, coarsest))
        self.x = np.zeros((offset[-1], 3))
        self.b = np.zeros((offset[-1], 3))
        self.rhs = np.zeros(3 * sizes[0])       # Z_1^T r, filled by the PCG's update pass
        self.solution = np.zeros(3 * sizes[0])  # B_1 rhs
        self.sizes = sizes
        self.modes = None  # the contact filter's modes at the last ``update``

    def update(self, model, blocks, constrained, normal):
        """Every level's matrix for the positive semi-definite spring ``blocks`` and the contact
        filter, the inverses of their diagonal blocks and the coarsest's Cholesky factor."""
        self.modes = constrained.copy()
        first_level_matrix(model.spring_ends, blocks, model.mass, self.aggregate, self.diagonal,
                           self.spring_slots, constrained, normal, self.values)
        galerkin(self.values, self.coarse_slot, self.nnz_offset)
        invert_diagonals(self.values, self.diagonal, self.node_offset, self.inv_diag)
        lo, hi = self.node_offset[-2], self.node_offset[-1]
        dense = _dense_level(self.values, self.indptr, self.indices, lo, hi)
        scale = max(float(np.max(np.diag(dense), initial=0.0)), 1e-300)
        empty = np.flatnonzero(np.diag(dense) <= 1e-12 * scale)
        dense[empty, :] = 0.0
        dense[:, empty] = 0.0
        dense[empty, empty] = scale
        dense[np.diag_indices_from(dense)] += _SHIFT * scale
        try:
            self.cholesky[:] = np.linalg.cholesky(dense)
        except np.linalg.LinAlgError:
            # semi-definite beyond the shift by rounding (constraints that nearly remove a
            # direction): a larger shift still leaves the V-cycle SPD
            dense[np.diag_indices_from(dense)] += 1e3 * _SHIFT * scale
            self.cholesky[:] = np.linalg.cholesky(dense)

    def arrays(self):
        """The arguments ``multilevel_pcg`` takes after the fine system's."""
        return (self.aggregate, self.rhs, self.solution, self.node_offset, self.indptr, self.indices,
                self.values, self.inv_diag, self.parent, self.cholesky, self.x, self.b)

    def solve(self, pcg, blocks, diagonal, b, y, constrained, normal, rtol, atol, max_iterations,
              mass=None, pairs=NO_PAIRS):
        """``FilteredPCG.solve`` (``pcg``'s buffers) with this preconditioner, as updated last."""
        m = pcg.model
        mass = m.mass if mass is None else mass
        return multilevel_pcg(m.spring_ends, blocks, mass, pcg.inv_mass, diagonal, pcg.inv_diag, b, y,
                              constrained, normal, rtol, atol, max_iterations, pcg.work, *pairs, *self.arrays())

    def apply(self, rhs):
        """B_1 rhs for a first-level vector (3 per node): for checks."""
        self.rhs[:] = rhs
        vcycle(self.rhs, self.solution, *self.arrays()[3:])
        return self.solution.copy()


@njit(cache=True, nogil=True)
def _dense_level(values, indptr, indices, lo, hi):
    """The matrix of nodes lo..hi as a dense (3 (hi - lo))^2 array."""
    size = hi - lo
    dense = np.zeros((3 * size, 3 * size))
    for p in range(lo, hi):
        for e in range(indptr[p], indptr[p + 1]):
            q = indices[e]
            for i in range(3):
                for j in range(3):
                    dense[3 * (p - lo) + i, 3 * (q - lo) + j] = values[e, 3 * i + j]
    return dense


@njit(inline="always")
def _add_block(values, slot, sign, H, S, T):
    """values[slot] += sign * S H T (S, T symmetric filters, H symmetric, all as 9 entries)."""
    for i in range(3):
        for j in range(3):
            total = 0.0
            for k in range(3):
                sk = S[3 * i + k]
                if sk == 0.0:
                    continue
                for m in range(3):
                    total += sk * H[3 * k + m] * T[3 * m + j]
            values[slot, 3 * i + j] += sign * total


@njit(cache=True, nogil=True, fastmath={"contract", "reassoc", "arcp", "nsz"})
def first_level_matrix(ends, blocks, mass, aggregate, diagonal, spring_slots, constrained, normal, values):
    """The first level's blocks of A_1 = Z_1^T S H S Z_1 (only its entries; the coarser
    levels' are summed from them by ``galerkin``)."""
    values[:, :] = 0.0
    Sa = np.empty(9)
    Sb = np.empty(9)
    for i in range(mass.shape[0]):
        filter_matrix(i, constrained, normal, Sa)
        d = diagonal[aggregate[i]]
        for k in range(9):
            values[d, k] += mass[i] * Sa[k]  # S^T M S = m S for a projector
    H = np.empty(9)
    for s in range(ends.shape[0]):
        a = ends[s, 0]
        b = ends[s, 1]
        free = constrained[a] == 0 and constrained[b] == 0
        if free:
            if aggregate[a] == aggregate[b]:
                continue  # a rigid translation does not stretch a spring inside its aggregate
            for t in range(4):
                sign = 1.0 if t < 2 else -1.0
                v = spring_slots[s, t]
                h0, h1, h2 = sign * blocks[s, 0], sign * blocks[s, 1], sign * blocks[s, 2]
                h3, h4, h5 = sign * blocks[s, 3], sign * blocks[s, 4], sign * blocks[s, 5]
                values[v, 0] += h0
                values[v, 1] += h1
                values[v, 2] += h2
                values[v, 3] += h1
                values[v, 4] += h3
                values[v, 5] += h4
                values[v, 6] += h2
                values[v, 7] += h4
                values[v, 8] += h5
            continue
        H[0], H[1], H[2] = blocks[s, 0], blocks[s, 1], blocks[s, 2]
        H[3], H[4], H[5] = blocks[s, 1], blocks[s, 3], blocks[s, 4]
        H[6], H[7], H[8] = blocks[s, 2], blocks[s, 4], blocks[s, 5]
        filter_matrix(a, constrained, normal, Sa)
        filter_matrix(b, constrained, normal, Sb)
        _add_block(values, spring_slots[s, 0], 1.0, H, Sa, Sa)
        _add_block(values, spring_slots[s, 1], 1.0, H, Sb, Sb)
        _add_block(values, spring_slots[s, 2], -1.0, H, Sa, Sb)
        _add_block(values, spring_slots[s, 3], -1.0, H, Sb, Sa)


@njit(cache=True, nogil=True)
def galerkin(values, coarse_slot, nnz_offset):
    """Each coarser level's blocks, A_{l+1} = Z^T A_l Z: the sums of the blocks between its nodes' children."""
    for e in range(nnz_offset[1], nnz_offset[-1]):
        for k in range(9):
            values[e, k] = 0.0
    for e in range(nnz_offset[-2]):
        t = coarse_slot[e]
        for k in range(9):
            values[t, k] += values[e, k]


@njit(cache=True, nogil=True)
def invert_diagonals(values, diagonal, node_offset, out):
    """Inverse of each node's 3x3 diagonal block, shifted by _SHIFT times its level's largest
    diagonal entry (a node held by contact has a zero block there)."""
    sym = np.empty(6)
    inv = np.empty((1, 6))
    for level in range(node_offset.shape[0] - 1):
        largest = 0.0
        for p in range(node_offset[level], node_offset[level + 1]):
            for k in (0, 4, 8):
                largest = max(largest, values[diagonal[p], k])
        shift = _SHIFT * largest if largest > 0.0 else 1.0
        for p in range(node_offset[level], node_offset[level + 1]):
            v = values[diagonal[p]]
            sym[0], sym[1], sym[2] = v[0] + shift, 0.5 * (v[1] + v[3]), 0.5 * (v[2] + v[6])
            sym[3], sym[4], sym[5] = v[4] + shift, 0.5 * (v[5] + v[7]), v[8] + shift
            _invert_diagonal(sym.reshape(1, 6), inv)
            w = inv[0]
            out[p, 0], out[p, 1], out[p, 2] = w[0], w[1], w[2]
            out[p, 3], out[p, 4], out[p, 5] = w[1], w[3], w[4]
            out[p, 6], out[p, 7], out[p, 8] = w[2], w[4], w[5]


@njit(inline="always")
def _relax(p, indptr, indices, values, inv_diag, x, b):
    """x_p += D_p^-1 (b_p - sum_q A_pq x_q): one block Gauss-Seidel update of node p."""
    r0, r1, r2 = b[p, 0], b[p, 1], b[p, 2]
    for e in range(indptr[p], indptr[p + 1]):
        q = indices[e]
        v = values[e]
        r0 -= v[0] * x[q, 0] + v[1] * x[q, 1] + v[2] * x[q, 2]
        r1 -= v[3] * x[q, 0] + v[4] * x[q, 1] + v[5] * x[q, 2]
        r2 -= v[6] * x[q, 0] + v[7] * x[q, 1] + v[8] * x[q, 2]
    w = inv_diag[p]
    x[p, 0] += w[0] * r0 + w[1] * r1 + w[2] * r2
    x[p, 1] += w[3] * r0 + w[4] * r1 + w[5] * r2
    x[p, 2] += w[6] * r0 + w[7] * r1 + w[8] * r2


@njit(cache=True, nogil=True, fastmath={"contract", "reassoc", "arcp", "nsz"})
def vcycle(rhs, solution, node_offset, indptr, indices, values, inv_diag, parent, cholesky, x, b):
    """solution = B_1 rhs, one symmetric V-cycle on A_1 from zero; returns rhs . solution."""
    levels = node_offset.shape[0] - 1
    for p in range(node_offset[1]):
        for k in range(3):
            b[p, k] = rhs[3 * p + k]
    for level in range(levels - 1):  # down: smooth, restrict the residual
        lo, hi = node_offset[level], node_offset[level + 1]
        for p in range(lo, hi):
            x[p, 0] = x[p, 1] = x[p, 2] = 0.0
        for _ in range(SWEEPS):
            for p in range(lo, hi):
                _relax(p, indptr, indices, values, inv_diag, x, b)
        for p in range(hi, node_offset[level + 2]):
            b[p, 0] = b[p, 1] = b[p, 2] = 0.0
        for p in range(lo, hi):
            r0, r1, r2 = b[p, 0], b[p, 1], b[p, 2]
            for e in range(indptr[p], indptr[p + 1]):
                q = indices[e]
                v = values[e]
                r0 -= v[0] * x[q, 0] + v[1] * x[q, 1] + v[2] * x[q, 2]
                r1 -= v[3] * x[q, 0] + v[4] * x[q, 1] + v[5] * x[q, 2]
                r2 -= v[6] * x[q, 0] + v[7] * x[q, 1] + v[8] * x[q, 2]
            t = parent[p]
            b[t, 0] += r0
            b[t, 1] += r1
            b[t, 2] += r2
    lo = node_offset[levels - 1]
    size = 3 * (node_offset[levels] - lo)
    y = np.empty(size)  # the coarsest level by its Cholesky factor: L y = b, L^T x = y
    for i in range(size):
        total = b[lo + i // 3, i % 3]
        for j in range(i):
            total -= cholesky[i, j] * y[j]
        y[i] = total / cholesky[i, i]
    for i in range(size - 1, -1, -1):
        total = y[i]
        for j in range(i + 1, size):
            total -= cholesky[j, i] * x[lo + j // 3, j % 3]
        x[lo + i // 3, i % 3] = total / cholesky[i, i]
    for level in range(levels - 2, -1, -1):  # up: prolong the correction, smooth backward
        lo, hi = node_offset[level], node_offset[level + 1]
        for p in range(lo, hi):
            t = parent[p]
            x[p, 0] += x[t, 0]
            x[p, 1] += x[t, 1]
            x[p, 2] += x[t, 2]
        for _ in range(SWEEPS):
            for p in range(hi - 1, lo - 1, -1):
                _relax(p, indptr, indices, values, inv_diag, x, b)
    total = 0.0
    for p in range(node_offset[1]):
        for k in range(3):
            solution[3 * p + k] = x[p, k]
            total += rhs[3 * p + k] * x[p, k]
    return total


@njit(cache=True, nogil=True, fastmath={"contract", "reassoc", "arcp", "nsz"})
def _restrict(r, aggregate, rhs):
    rhs[:] = 0.0
    for i in range(r.shape[0]):
        g = 3 * aggregate[i]
        rhs[g] += r[i, 0]
        rhs[g + 1] += r[i, 1]
        rhs[g + 2] += r[i, 2]


@njit(cache=True, nogil=True, fastmath={"contract", "reassoc", "arcp", "nsz"})
def multilevel_pcg(ends, blocks, mass, inv_mass, diagonal, inv_diag, b, y, constrained, normal, rtol, atol,
                   max_iterations, work, pair_ends, pair_weights, pair_blocks, aggregate, rhs, solution,
                   node_offset, indptr, indices, values, level_inv_diag, parent, cholesky, lx, lb):
    """``pcg.filtered_pcg`` with the multilevel preconditioner P^-1 = S D^-1 S + S Z_1 B_1 Z_1^T S:
    the same arguments up to ``pair_blocks``, then ``Multilevel.arrays()``; the same result."""
    n = b.shape[0]
    _invert_diagonal(diagonal, inv_diag)
    _filter(y, constrained, normal)
    r = work[0]
    q = work[1]
    s = work[2]
    c = work[3]
    for i in range(n):
        for k in range(3):
            c[i, k] = 0.0
            r[i, k] = b[i, k]
    _filter(r, constrained, normal)
    _precondition(inv_diag, r, s, constrained, normal)
    _restrict(r, aggregate, rhs)
    # the stopping test measures the residual as block Jacobi does, r . S D^-1 S r: the
    # coarse term weighs smooth residuals, and stopping on it left the local ones, which
    # decide the contact impulses, larger (more Newton iterations)
    reference = dot(r, s)
    if reference <= 0.0 or _largest_per_mass(r, inv_mass) <= atol:
        y[:] = 0.0
        return 0
    hessian_product(ends, blocks, mass, y, q)
    pair_product(pair_ends, pair_weights, pair_blocks, y, q)
    for i in range(n):
        for k in range(3):
            r[i, k] = b[i, k] - q[i, k]
    _filter(r, constrained, normal)
    _precondition(inv_diag, r, s, constrained, normal)
    _restrict(r, aggregate, rhs)
    local = dot(r, s)
    delta = local + vcycle(rhs, solution, node_offset, indptr, indices, values, level_inv_diag,
                           parent, cholesky, lx, lb)
    _new_direction(c, s, 0.0, aggregate, solution, True, constrained, normal)
    largest = _largest_per_mass(r, inv_mass)
    target = rtol * rtol * reference
    it = 0
    while local > target and largest > atol and it < max_iterations:
        hessian_product(ends, blocks, mass, c, q)
        pair_product(pair_ends, pair_weights, pair_blocks, c, q)
        curvature = _filter_dot(q, c, constrained, normal)
        if curvature <= 0.0:
            return -(it + 1)
        alpha = delta / curvature
        local, largest = _update_precondition(alpha, c, q, y, r, s, inv_diag, inv_mass,
                                              constrained, normal, aggregate, rhs, True)
        new_delta = local + vcycle(rhs, solution, node_offset, indptr, indices, values, level_inv_diag,
                            parent, cholesky, lx, lb)
        beta = new_delta / delta
        delta = new_delta
        _new_direction(c, s, beta, aggregate, solution, True, constrained, normal)
        it += 1
    return it
