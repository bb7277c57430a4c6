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
aggregate, about 6^3 aggregates), factorised by banded Cholesky (aggregates are
numbered in lattice order, so A_c is banded).  The preconditioner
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
from scipy.linalg import cholesky_banded


#: aggregates per lattice edge, about, and particles per aggregate edge at least.  Smaller
#: aggregates take fewer CG iterations, but the coarse system (banded, half-bandwidth
#: b ~ 3 m^2 for m aggregates per edge) then costs more: its factor about 3 m^3 b^2 per
#: step and its solves 4 b per unknown per CG iteration, read from memory each time.
#: Measured on the same-jelly landing at n = 30, back to back on one core (ms per step, CG
#: per Newton, ms per CG iteration): edge 4 281 (13.7, 2.70), 5 267 (15.2, 2.37), 6 279
#: (16.8, 2.27), and edge 3 374 (11.4) in another run; at n = 16 edge 3 32.8, 4 22.9, 6 25.3.
#: Again with the contact solve of 63d9fa3: edge 5 218 ms (9.93 CG per Newton), 4 212 (8.96), 3 240
#: (7.42).  At edge 3 (3000 unknowns, half-bandwidth 335) the coarse matrix costs 8 ms and its
#: banded factor 12 ms a step and a coarse solve 0.94 ms a CG iteration; SciPy's sparse LU
#: (SuperLU, minimum-degree ordering) factors it in 55 ms and solves in 0.86 ms, so a
#: general sparse factor does not make smaller aggregates pay either.
AGGREGATES_PER_EDGE = 6
MIN_AGGREGATE_EDGE = 4


def aggregate_edge(n: int) -> int:
    """Particles per aggregate edge for an n-lattice: about n / AGGREGATES_PER_EDGE, at
    least MIN_AGGREGATE_EDGE."""
    return max(MIN_AGGREGATE_EDGE, round(n / AGGREGATES_PER_EDGE))


def lattice_aggregates(n: int, edge: int) -> tuple[np.ndarray, int]:
    """Aggregate of each particle of the n^3 lattice (flat index (a n + b) n + c), cubes
    of edge^3 particles (smaller at the far faces), and the number of aggregates,
    numbered in lattice order so that neighbours are near in number."""
    per_edge = -(-n // edge)
    idx = np.arange(n) // edge
    a, b, c = np.meshgrid(idx, idx, idx, indexing="ij")
    return ((a * per_edge + b) * per_edge + c).reshape(-1).astype(np.int64), per_edge ** 3


def coarse_bandwidth(n: int, edge: int) -> int:
    """Half-bandwidth of A_c: aggregates joined by a spring are at most one apart along
    each lattice axis (springs span at most 2 particles), m^2 + m + 1 apart in number."""
    m = -(-n // edge)
    return 3 * (m * m + m + 1) + 2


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
    """solution = A_c^-1 rhs by its banded Cholesky factor L, stored by columns:
    factor[j, k] = L[j + k, j]; returns rhs . solution."""
    size = rhs.shape[0]
    width = factor.shape[1]
    for j in range(size):
        solution[j] = rhs[j]
    for j in range(size):  # L y = rhs, a column at a time
        value = solution[j] / factor[j, 0]
        solution[j] = value
        for k in range(1, min(width, size - j)):
            solution[j + k] -= factor[j, k] * value
    for j in range(size - 1, -1, -1):  # L^T u = y
        total = solution[j]
        for k in range(1, min(width, size - j)):
            total -= factor[j, k] * solution[j + k]
        solution[j] = total / factor[j, 0]
    total = 0.0
    for i in range(size):
        total += rhs[i] * solution[i]
    return total


@njit(inline="always")
def _add(out, row, col, value):
    """A_c[row, col] += value, kept only in the lower triangle: out[col, row - col]."""
    if row >= col:
        out[col, row - col] += value


@njit(inline="always")
def _add_sandwich(out, row, col, sign, H, S, T):
    """A_c[row:row+3, col:col+3] += sign * S^T H T (S, T symmetric 3x3 as 9 entries)."""
    for i in range(3):
        for j in range(3):
            if row + i < col + j:
                continue
            total = 0.0
            for k in range(3):
                sk = S[3 * k + i]
                if sk == 0.0:
                    continue
                for m in range(3):
                    total += sk * H[3 * k + m] * T[3 * m + j]
            out[col + j, row + i - col - j] += sign * total


@njit(cache=True, nogil=True)
def coarse_matrix(ends, blocks, mass, aggregate, constrained, normal, out):
    """The lower triangle of A_c = Z^T S H S Z, banded by columns (out[j, i - j] = A_c[i, j],
    overwritten), for H = M + sum_s G_s^T H_s G_s with ``blocks`` the (positive
    semi-definite) spring blocks H_s as 6 entries."""
    out[:, :] = 0.0
    Sa = np.empty(9)
    Sb = np.empty(9)
    for i in range(mass.shape[0]):
        filter_matrix(i, constrained, normal, Sa)
        g = 3 * aggregate[i]
        for r in range(3):
            for c in range(r + 1):
                out[g + c, r - c] += mass[i] * Sa[3 * r + c]  # S^T M S = m S for a projector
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
                    _add(out, ga + r, ga + c, value)
                    _add(out, gb + r, gb + c, value)
                    _add(out, ga + r, gb + c, -value)
                    _add(out, gb + r, ga + c, -value)
            continue
        # the spring couples (S_a Z_a - S_b Z_b): S_a H S_a, S_b H S_b, -S_a H S_b, -S_b H S_a
        filter_matrix(a, constrained, normal, Sa)
        filter_matrix(b, constrained, normal, Sb)
        _add_sandwich(out, ga, ga, 1.0, H, Sa, Sa)
        _add_sandwich(out, gb, gb, 1.0, H, Sb, Sb)
        _add_sandwich(out, ga, gb, -1.0, H, Sa, Sb)
        _add_sandwich(out, gb, ga, -1.0, H, Sb, Sa)


def banded_to_dense(band: np.ndarray) -> np.ndarray:
    """The symmetric matrix whose lower triangle ``band`` holds by columns (for checks)."""
    size, width = band.shape
    dense = np.zeros((size, size))
    for k in range(width):
        j = np.arange(size - k)
        dense[j + k, j] = band[j, k]
        dense[j, j + k] = band[j, k]
    return dense


def body_aggregates(model, edge: int | None = None) -> tuple[np.ndarray, int, int]:
    """Aggregate of each particle of a model of any bodies: blocks of edge^3 lattice points of
    each body (``edge`` per body from its lattice's longest side unless given), numbered body
    by body in lattice order with the empty blocks left out; also the half-bandwidth of A_c."""
    aggregate = np.empty(model.num_particles, dtype=np.int64)
    count = 0
    for info in model.bodies:
        coords = info.lattice
        e = aggregate_edge(int(coords.max()) + 1) if edge is None else int(edge)
        per_edge = -(-(coords.max(axis=0) + 1) // e)
        block = coords // e
        flat = (block[:, 0] * per_edge[1] + block[:, 1]) * per_edge[2] + block[:, 2]
        used, local = np.unique(flat, return_inverse=True)
        aggregate[info.start:info.stop] = count + local
        count += len(used)
    ends = model.spring_ends
    apart = int(np.max(np.abs(aggregate[ends[:, 0]] - aggregate[ends[:, 1]]))) if len(ends) else 0
    return aggregate, count, 3 * apart + 2


class CoarseLevel:
    """Aggregates of one model's lattices, and the factor of A_c at the last ``update``."""

    def __init__(self, model, edge: int | None = None):
        if model.num_bodies == 1 and model.bodies[0].shape == "cube":
            self.edge = aggregate_edge(model.n) if edge is None else int(edge)
            self.aggregate, self.num_aggregates = lattice_aggregates(model.n, self.edge)
            bandwidth = coarse_bandwidth(model.n, self.edge)
        else:
            self.edge = edge
            self.aggregate, self.num_aggregates, bandwidth = body_aggregates(model, edge)
        size = 3 * self.num_aggregates
        width = min(size, bandwidth + 1)
        self.matrix = np.zeros((size, width))  # lower triangle of A_c by columns
        self.factor = np.zeros((size, width))  # its Cholesky factor, stored alike
        self.rhs = np.zeros(size)
        self.solution = np.zeros(size)

    def update(self, model, blocks, constrained, normal):
        """A_c = Z^T S H S Z for the positive semi-definite spring ``blocks`` and the
        contact filter, and its banded Cholesky factor."""
        coarse_matrix(model.spring_ends, blocks, model.mass, self.aggregate, constrained, normal, self.matrix)
        band = self.matrix
        diag = band[:, 0].copy()
        # an aggregate whose particles all stick (or all slide on one plane) has no motion
        # there: its coarse unknown is empty, so make it a decoupled identity row
        empty = np.flatnonzero(diag <= 1e-12 * diag.max())
        if empty.size:
            band[empty, :] = 0.0                       # column j below the diagonal
            for k in range(1, band.shape[1]):          # row j left of the diagonal
                rows = empty[empty >= k]
                band[rows - k, k] = 0.0
            band[empty, 0] = 1.0
        try:
            self.factor[:] = cholesky_banded(band.T, lower=True).T
        except np.linalg.LinAlgError:
            # semi-definite by rounding (constraints that nearly remove a direction):
            # a shift of 1e-10 of the largest diagonal entry leaves the preconditioner SPD
            band[:, 0] += 1e-10 * diag.max()
            self.factor[:] = cholesky_banded(band.T, lower=True).T
