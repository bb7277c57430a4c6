"""Energies (J) of a state: kinetic, gravitational, spring potential and their total."""
from __future__ import annotations

import numpy as np

from .spring_forces import spring_energy


def energies(model, state) -> dict:
    """``kinetic``, ``spring``, ``gravity`` (zero at the origin) and ``total``, in J.

    Dampers and contact only remove energy, so with them the total can only fall.
    """
    m = model.mass
    kinetic = 0.5 * float(np.einsum("i,ij,ij->", m, state.v, state.v))
    gravity = -float(np.einsum("i,ij,j->", m, state.x, model.gravity))
    spring = float(spring_energy(state.x, model.spring_ends, model.rest_length, model.spring_stiffness))
    return {"kinetic": kinetic, "spring": spring, "gravity": gravity,
            "total": kinetic + spring + gravity}
