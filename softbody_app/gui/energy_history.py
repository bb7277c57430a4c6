"""A fixed-size ring buffer of energy samples (J) against simulated time (s) for the live plot."""
from __future__ import annotations

import numpy as np

#: the columns of one sample, in order
ENERGY_COLUMNS = ("time", "kinetic", "spring", "gravity", "total")


class EnergyHistory:
    """The last ``capacity`` samples of (t, kinetic, spring, gravity, total).

    Appending is O(1) and allocation-free, so sampling once per frame costs nothing;
    older samples are overwritten when the buffer is full.
    """

    def __init__(self, capacity: int = 3000):
        if capacity < 2:
            raise ValueError(f"capacity: must be >= 2 samples (got {capacity})")
        self._data = np.empty((capacity, len(ENERGY_COLUMNS)))
        self._count = 0   # samples ever appended since the last clear
        self.capacity = capacity

    def __len__(self) -> int:
        return min(self._count, self.capacity)

    def clear(self) -> None:
        self._count = 0

    def append(self, time: float, energy: dict) -> None:
        row = self._data[self._count % self.capacity]
        row[0] = time
        for i, name in enumerate(ENERGY_COLUMNS[1:], start=1):
            row[i] = energy[name]
        self._count += 1

    def arrays(self) -> dict:
        """Oldest-first copies of each column, keyed by ``ENERGY_COLUMNS``."""
        n = len(self)
        start = self._count % self.capacity if self._count > self.capacity else 0
        order = (np.arange(n) + start) % self.capacity
        data = self._data[order]
        return {name: data[:, i].copy() for i, name in enumerate(ENERGY_COLUMNS)}

    def latest(self) -> dict | None:
        if not self._count:
            return None
        row = self._data[(self._count - 1) % self.capacity]
        return dict(zip(ENERGY_COLUMNS, row.tolist()))
