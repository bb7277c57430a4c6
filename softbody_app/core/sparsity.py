"""The block sparsity pattern of the implicit Euler Hessian, built once per model.

The (3N, 3N) Hessian has a 3x3 block on the diagonal for every particle and two
off-diagonal blocks, (a, b) and (b, a), for every spring.  It is stored as a SciPy
BSR matrix; the pattern and the map from spring blocks to BSR slots are computed
here once, so a step only writes values.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True, eq=False)
class HessianPattern:
    matrix: sp.bsr_matrix     #: the (3N, 3N) BSR matrix; ``matrix.data`` is written in place
    diag_slot: np.ndarray     #: (N,) slot of block (i, i)
    ab_slot: np.ndarray       #: (S,) slot of block (a, b) of spring s
    ba_slot: np.ndarray       #: (S,) slot of block (b, a) of spring s


def hessian_pattern(num_particles: int, spring_ends: np.ndarray) -> HessianPattern:
    n = num_particles
    a, b = spring_ends[:, 0], spring_ends[:, 1]
    diag = np.arange(n)
    rows = np.concatenate([diag, a, b])
    cols = np.concatenate([diag, b, a])
    keys = rows.astype(np.int64) * n + cols
    unique, slot_of = np.unique(keys, return_inverse=True)
    block_rows = unique // n
    indices = (unique % n).astype(np.int32)
    indptr = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(np.bincount(block_rows, minlength=n), out=indptr[1:])
    data = np.zeros((len(unique), 3, 3))
    matrix = sp.bsr_matrix((data, indices, indptr), shape=(3 * n, 3 * n))
    s = len(a)
    return HessianPattern(matrix, slot_of[:n].astype(np.int64), slot_of[n:n + s].astype(np.int64),
                          slot_of[n + s:].astype(np.int64))
