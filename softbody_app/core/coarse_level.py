"""The coarse level of a two-level preconditioner for the implicit solve.

Block Jacobi only lets information cross one spring per CG iteration, so CG needs
about as many iterations as the slowest error takes to cross the body, and that
grows with the stiffness of a step against the masses, h^2 k / m.  A lattice that
keeps its jelly while it is refined has h^2 k / m growing as n^2 (k ~ spacing,
m ~ spacing^3), and block-Jacobi CG's iterations grew as n: 9.4, 21.8 and 34.1 per
Newton iteration at n = 10, 20 and 30.

The coarse level removes those slow errors at once.  The body's lattice is cut into
cubes of ``edge``^3 particles (aggregates); the coarse space Z moves each aggregate
as a rigid translation, filtered by each particle's contact constraint (S Z), and
the coarse matrix is the Galerkin product  A_c = Z^T S H S Z  (3 unknowns per
aggregate, a few hundred in all), factorised by dense Cholesky.  The preconditioner
becomes  P^-1 = S D^-1 S + S Z A_c^-1 Z^T S  (block Jacobi plus the coarse
correction, "additive two-level"), symmetric positive definite on the filtered
subspace like block Jacobi alone, so CG keeps its guarantees.

A_c is built from the clamped (positive semi-definite) spring blocks once per step;
the Hessian and the contact set change within a step, which only makes the
preconditioner a little less exact, never indefinite.
"""
from __future__ import annotations

import numpy as np
from numba import njit


#: aggregates per lattice edge at most.  Its dense factor and solves cost (3G)^3 / 3 per
#: step and 2 (3G)^2 per CG iteration for G aggregates; measured on the same-jelly landing
#: (ms per step): n = 16 edge 3 (216 aggregates) 32.8, edge 4 (64) 22.9, edge 6 25.3;
#: n = 30 edge 5 (216) 303, edge 6 (125) 310, edge 8 339, edge 3 (1000) 1023
MAX_AGGREGATES_PER_EDGE = 5


def aggregate_edge(n: int) -> int:
    """Particles per aggregate edge for an n-lattice: about n / 5, at least 2."""
    return max(2, -(-n // MAX_AGGREGATES_PER_EDGE))


def lattice_aggregates(n: int, edge: int) -> tuple[np.ndarray, int]:
    """Aggregate of each particle of the n^3 lattice (flat index (a n + b) n + c), cubes
    of edge^3 particles (smaller at the far faces), and the number of aggregates."""
    per_edge = -(-n // edge)
    idx = np.arange(n) // edge
    a, b, c = np.meshgrid(idx, idx, idx, indexing="ij")
    return ((a * per_edge + b) * per_edge + c).reshape(-1).astype(np.int64), per_edge ** 3


@njit(inline="always")
def filter_matrix(i, constrained, normal, out):
    """Particle i's contact filter S_i as 9 entries: I free, I - n n^T sliding, 0 sticking."""
    for k in range(9):
        out[k] = 0.0
    if constrained[i] == 2:
        return
    for k in range(3):
        out[4 * k] = 1.0
    if constrained[i] == 1:
        for r in range(3):
            for c in range(3):
                out[3 * r + c] -= normal[i, r] * normal[i, c]


@njit(cache=True, nogil=True, fastmath={"contract", "reassoc", "arcp", "nsz"})
def coarse_solve(factor, rhs, solution):
    """solution = A_c^-1 rhs by the Cholesky factor L (forward, then backward along L's
    rows); returns rhs . solution.  An empty factor (no coarse level) returns 0."""
    size = rhs.shape[0]
    for i in range(size):
        total = rhs[i]
        for j in range(i):
            total -= factor[i, j] * solution[j]
        solution[i] = total / factor[i, i]
    for i in range(size - 1, -1, -1):
        solution[i] /= factor[i, i]
        value = solution[i]
        for j in range(i):
            solution[j] -= factor[i, j] * value
    total = 0.0
    for i in range(size):
        total += rhs[i] * solution[i]
    return total


@njit(inline="always")
def _add_sandwich(out, row, col, sign, H, S, T):
    """out[row:row+3, col:col+3] += sign * S^T H T (S, T symmetric 3x3 as 9 entries)."""
    for i in range(3):
        for j in range(3):
            total = 0.0
            for k in range(3):
                sk = S[3 * k + i]
                if sk == 0.0:
                    continue
                for m in range(3):
                    total += sk * H[3 * k + m] * T[3 * m + j]
            out[row + i, col + j] += sign * total


@njit(cache=True, nogil=True)
def coarse_matrix(ends, blocks, mass, aggregate, constrained, normal, out):
    """out = Z^T S H S Z (3G x 3G, overwritten) for H = M + sum_s G_s^T H_s G_s with
    ``blocks`` the (positive semi-definite) spring blocks H_s as 6 entries."""
    out[:, :] = 0.0
    n = mass.shape[0]
    S = np.empty((n, 9))
    for i in range(n):
        filter_matrix(i, constrained, normal, S[i])
        g = 3 * aggregate[i]
        for r in range(3):
            for c in range(3):
                out[g + r, g + c] += mass[i] * S[i, 3 * r + c]  # S^T M S = m S for a projector
    H = np.empty(9)
    for s in range(ends.shape[0]):
        a = ends[s, 0]
        b = ends[s, 1]
        ga = 3 * aggregate[a]
        gb = 3 * aggregate[b]
        free = constrained[a] == 0 and constrained[b] == 0
        if free and ga == gb:
            continue  # a rigid translation does not stretch a spring inside its aggregate
        H[0], H[1], H[2] = blocks[s, 0], blocks[s, 1], blocks[s, 2]
        H[3], H[4], H[5] = blocks[s, 1], blocks[s, 3], blocks[s, 4]
        H[6], H[7], H[8] = blocks[s, 2], blocks[s, 4], blocks[s, 5]
        if free:
            for r in range(3):
                for c in range(3):
                    value = H[3 * r + c]
                    out[ga + r, ga + c] += value
                    out[gb + r, gb + c] += value
                    out[ga + r, gb + c] -= value
                    out[gb + r, ga + c] -= value
            continue
        # the spring couples (S_a Z_a - S_b Z_b): S_a H S_a, S_b H S_b, -S_a H S_b, -S_b H S_a
        _add_sandwich(out, ga, ga, 1.0, H, S[a], S[a])
        _add_sandwich(out, gb, gb, 1.0, H, S[b], S[b])
        _add_sandwich(out, ga, gb, -1.0, H, S[a], S[b])
        _add_sandwich(out, gb, ga, -1.0, H, S[b], S[a])


class CoarseLevel:
    """Aggregates of one model's lattice, and the factor of A_c at the last ``update``."""

    def __init__(self, model, edge: int | None = None):
        self.edge = aggregate_edge(model.n) if edge is None else int(edge)
        self.aggregate, self.num_aggregates = lattice_aggregates(model.n, self.edge)
        size = 3 * self.num_aggregates
        self.matrix = np.zeros((size, size))
        self.factor = np.zeros((size, size))  # lower Cholesky factor of A_c
        self.rhs = np.zeros(size)
        self.solution = np.zeros(size)

    def update(self, model, blocks, constrained, normal):
        """A_c = Z^T S H S Z for the positive semi-definite spring ``blocks`` and the
        contact filter, and its Cholesky factor."""
        coarse_matrix(model.spring_ends, blocks, model.mass, self.aggregate, constrained, normal, self.matrix)
        a = self.matrix
        diag = np.diag(a).copy()
        # an aggregate whose particles all stick (or all slide on one plane) has no motion
        # there: its coarse unknown is empty, so make it a decoupled identity row
        empty = diag <= 1e-12 * diag.max()
        if empty.any():
            a[empty, :] = 0.0
            a[:, empty] = 0.0
            a[empty, empty] = 1.0
        try:
            self.factor[:] = np.linalg.cholesky(a)
        except np.linalg.LinAlgError:
            # semi-definite by rounding (constraints that nearly remove a direction):
            # a shift of 1e-10 of the largest diagonal entry leaves the preconditioner SPD
            a[np.diag_indices_from(a)] += 1e-10 * diag.max()
            self.factor[:] = np.linalg.cholesky(a)
