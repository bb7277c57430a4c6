"""The per-spring-buffer-then-gather kernels, kept as the threads bench's point of comparison.

Before ``parallel.SpringBlocks`` the threaded force and Hessian-product passes wrote every
spring's term into a per-spring buffer (the springs split over the threads), then each particle
summed its own springs' terms through an adjacency of its incident springs in spring order (the
particles split over the threads).  That gives the serial scatter's bits too, but on one thread
it cost more than the scatter (the buffer is written, then read back through the adjacency);
``threads.kernel_rows`` times both designs side by side.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..core.parallel import CHUNK
from ..core.pcg import _block_times
from ..core.spring_forces import _spring_force


class Incidence:
    """Each particle's incident springs in spring order: particle i's are
    ``spring[offsets[i]:offsets[i + 1]]`` with ``sign`` +1 where i is the first end, -1 where
    it is the second; ``per_spring`` (S, 3) is the buffer the kernels write before they gather."""

    def __init__(self, ends: np.ndarray, num_particles: int):
        flat = np.ascontiguousarray(ends).reshape(-1)
        order = np.argsort(flat, kind="stable")  # by particle, then spring order within it
        self.spring = (order // 2).astype(np.int64)
        self.sign = np.where(order % 2 == 0, 1.0, -1.0)
        self.offsets = np.zeros(num_particles + 1, dtype=np.int64)
        np.cumsum(np.bincount(flat, minlength=num_particles), out=self.offsets[1:])
        self.per_spring = np.zeros((ends.shape[0], 3))

    def arrays(self):
        return self.offsets, self.spring, self.sign, self.per_spring


@njit(inline="always")
def _gather_rows(lo, hi, offsets, spring, sign, per_spring, out):
    """out[i] += sum of sign * per_spring[s] over i's springs s, in spring order, i in [lo, hi)."""
    for i in range(lo, hi):
        f0 = out[i, 0]
        f1 = out[i, 1]
        f2 = out[i, 2]
        for e in range(offsets[i], offsets[i + 1]):
            s = spring[e]
            g = sign[e]
            f0 += g * per_spring[s, 0]
            f1 += g * per_spring[s, 1]
            f2 += g * per_spring[s, 2]
        out[i, 0] = f0
        out[i, 1] = f1
        out[i, 2] = f2


@njit(cache=True, nogil=True, parallel=True)
def spring_forces_gathered(x, v, ends, rest_length, stiffness, damping, offsets, spring, sign, per_spring,
                           force):
    """``spring_forces.spring_forces_blocked``'s result by the per-spring buffer and gather."""
    springs = ends.shape[0]
    for c in prange((springs + CHUNK - 1) // CHUNK):
        for s in range(c * CHUNK, min(springs, c * CHUNK + CHUNK)):
            f0, f1, f2 = _spring_force(x, v, ends, rest_length, stiffness, damping, s)
            per_spring[s, 0] = f0
            per_spring[s, 1] = f1
            per_spring[s, 2] = f2
    n = force.shape[0]
    for c in prange((n + CHUNK - 1) // CHUNK):
        force[c * CHUNK:min(n, c * CHUNK + CHUNK)] = 0.0
        _gather_rows(c * CHUNK, min(n, c * CHUNK + CHUNK), offsets, spring, sign, per_spring, force)


@njit(cache=True, nogil=True, parallel=True)
def hessian_product_gathered(ends, blocks, mass, p, out, offsets, spring, sign, per_spring):
    """``pcg.hessian_product_blocked``'s result by the per-spring buffer and gather."""
    springs = ends.shape[0]
    for c in prange((springs + CHUNK - 1) // CHUNK):
        for s in range(c * CHUNK, min(springs, c * CHUNK + CHUNK)):
            f0, f1, f2 = _block_times(blocks, ends, p, s)
            per_spring[s, 0] = f0
            per_spring[s, 1] = f1
            per_spring[s, 2] = f2
    n = out.shape[0]
    for c in prange((n + CHUNK - 1) // CHUNK):
        for i in range(c * CHUNK, min(n, c * CHUNK + CHUNK)):
            out[i, 0] = mass[i] * p[i, 0]
            out[i, 1] = mass[i] * p[i, 1]
            out[i, 2] = mass[i] * p[i, 2]
        _gather_rows(c * CHUNK, min(n, c * CHUNK + CHUNK), offsets, spring, sign, per_spring, out)
