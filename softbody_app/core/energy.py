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
    out = {"kinetic": kinetic, "spring": spring, "gravity": gravity,
           "total": kinetic + spring + gravity}
    if len(getattr(model, "bodies", ())) > 1:
        out["bodies"] = body_energies(model, state)
    return out


def body_energies(model, state) -> list:
    """The same four energies of each body (springs never join two bodies), in J."""
    m = model.mass
    kinetic = 0.5 * np.bincount(model.body, m * np.einsum("ij,ij->i", state.v, state.v), len(model.bodies))
    gravity = -np.bincount(model.body, m * (state.x @ model.gravity), len(model.bodies))
    ends = model.spring_ends
    stretch = np.linalg.norm(state.x[ends[:, 0]] - state.x[ends[:, 1]], axis=1) - model.rest_length
    spring = np.bincount(model.body[ends[:, 0]], 0.5 * model.spring_stiffness * stretch ** 2, len(model.bodies))
    return [{"name": info.name, "kinetic": float(k), "spring": float(s), "gravity": float(g),
             "total": float(k + s + g)} for info, k, s, g in zip(model.bodies, kinetic, spring, gravity)]
