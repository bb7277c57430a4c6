"""The implicit Euler Hessian as a SciPy sparse matrix, from its spring blocks.

The solver never forms this matrix (its product runs over the springs, see ``pcg``);
this is the same operator as a (3N, 3N) ``scipy.sparse`` matrix, for checking the
solver against SciPy's sparse solvers and for users who want the matrix itself.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

# the six distinct entries of a symmetric 3x3 block, in row-major order of all nine
_FULL = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])


def full_blocks(six: np.ndarray) -> np.ndarray:
    """(K, 6) symmetric blocks (00, 01, 02, 11, 12, 22) -> (K, 3, 3)."""
    return six[:, _FULL]


def hessian_matrix(spring_ends: np.ndarray, blocks: np.ndarray, mass: np.ndarray) -> sp.bsr_matrix:
    """H = M + sum_s G_s^T H_s G_s as a (3N, 3N) BSR matrix with 3x3 blocks."""
    n = len(mass)
    a, b = spring_ends[:, 0], spring_ends[:, 1]
    spring = full_blocks(blocks)
    diag = np.zeros((n, 3, 3))
    diag[:, [0, 1, 2], [0, 1, 2]] = mass[:, None]
    np.add.at(diag, a, spring)
    np.add.at(diag, b, spring)
    rows = np.concatenate([np.arange(n), a, b])
    cols = np.concatenate([np.arange(n), b, a])
    data = np.concatenate([diag, -spring, -spring])
    order = np.lexsort((cols, rows))
    rows, cols, data = rows[order], cols[order], data[order]
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    return sp.bsr_matrix((data, cols, indptr), shape=(3 * n, 3 * n))
