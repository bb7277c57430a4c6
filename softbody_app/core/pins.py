"""Pinned particles: fixed in place as constraints, not as stiff springs.

A pinned particle does not move at all, with every integrator: the explicit methods
zero its acceleration in every stage and its velocity is zero, so each stage leaves
its position exactly where it was (then ``hold`` undoes anything contact did); implicit
Euler removes its three degrees of freedom from the Newton solve with the same PCG
filter that fixes a sticking contact (the particle starts at x0, its gradient rows
are zeroed and it is kept out of the contact set).

The mask and the index array are built once per ``pin``/``unpin``, so a step costs
one fancy-indexed assignment, not a Python loop.
"""
from __future__ import annotations

import numpy as np


class Pins:
    """Which of ``num_particles`` particles are pinned: ``mask`` (N,) bool and ``index`` (P,)."""

    def __init__(self, num_particles: int, indices=()):
        self.mask = np.zeros(num_particles, dtype=bool)
        self.index = np.zeros(0, dtype=np.int64)
        self.set(indices)

    def __len__(self) -> int:
        return int(self.index.size)

    def __bool__(self) -> bool:
        return self.index.size > 0

    def _checked(self, indices) -> np.ndarray:
        given = np.asarray(list(np.atleast_1d(indices))).ravel()
        n = self.mask.size
        if given.size and (given.dtype.kind not in "iu"):  # 1.7 or True would pin another particle
            bad = next(v for v in given.tolist() if isinstance(v, bool) or not isinstance(v, int))
            raise ValueError(f"pinned: particle indices must be integers in [0, {n - 1}] (got {bad!r})")
        idx = given.astype(np.int64)
        bad = idx[(idx < 0) | (idx >= n)]
        if bad.size:
            raise ValueError(f"pinned: particle indices must be in [0, {n - 1}] (got {int(bad[0])})")
        return idx

    def set(self, indices) -> None:
        self.mask[:] = False
        self.mask[self._checked(indices)] = True
        self.index = np.flatnonzero(self.mask)

    def add(self, indices) -> None:
        self.mask[self._checked(indices)] = True
        self.index = np.flatnonzero(self.mask)

    def remove(self, indices) -> None:
        self.mask[self._checked(indices)] = False
        self.index = np.flatnonzero(self.mask)

    def as_list(self) -> list:
        return [int(i) for i in self.index]

    # --- applied by the integrators ------------------------------------------------------
    def zero_rows(self, array) -> None:
        """array[pinned] = 0 in place (accelerations, velocities, gradients)."""
        if self.index.size:
            array[self.index] = 0.0

    def place(self, x, x0) -> None:
        """x[pinned] = x0[pinned], in place."""
        if self.index.size:
            x[self.index] = x0[self.index]

    def hold(self, x, v, x0) -> None:
        """x[pinned] = x0[pinned], v[pinned] = 0, in place (the end of a step)."""
        if self.index.size:
            x[self.index] = x0[self.index]
            v[self.index] = 0.0
