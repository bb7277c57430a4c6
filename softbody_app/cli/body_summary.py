"""The bodies of a run as the CLI reports them: per-particle body index, per-body summaries.

A single-body model without the multi-body fields (``model.body``, ``model.bodies``) is
one body named "body" holding every particle, so that old and new models print alike.
"""
from __future__ import annotations

import numpy as np

ENERGY_KEYS = ("kinetic", "spring", "gravity", "total")  #: J, as ``Simulation.energies``


def particle_bodies(model) -> np.ndarray:
    """(N,) int32: the body index of each particle (all 0 for a one-body model)."""
    body = getattr(model, "body", None)
    if body is None:
        return np.zeros(model.num_particles, dtype=np.int32)
    return np.asarray(body, dtype=np.int32)


def body_summaries(model, energies=None) -> list[dict]:
    """One dict per body in scene order: name, shape, particles, particle range [start,
    stop), mass (kg) and, given ``Simulation.energies()["bodies"]``, its energies (J)."""
    infos = getattr(model, "bodies", None) or ()
    if not infos:
        rows = [{"name": "body", "shape": "cube", "start": 0, "stop": model.num_particles,
                 "mass": float(np.sum(model.mass))}]
    else:
        rows = [{"name": b.name, "shape": b.shape, "start": int(b.start), "stop": int(b.stop),
                 "mass": float(np.sum(model.mass[b.start:b.stop]))} for b in infos]
    for i, row in enumerate(rows):
        row["particles"] = row["stop"] - row["start"]
        if energies is not None and i < len(energies):
            row["energy"] = {k: float(energies[i][k]) for k in ENERGY_KEYS}
    return rows


def body_lines(rows) -> list[str]:
    """Human lines naming each body, e.g. ``body 1 "top" (cube): 1000 particles, 1000 kg, E = 12.3 J``."""
    lines = []
    for i, row in enumerate(rows):
        energy = row.get("energy")
        tail = f", total energy {energy['total']:.1f} J" if energy else ""
        lines.append(f"  body {i} {row['name']!r} ({row['shape']}): {row['particles']} particles, "
                     f"{row['mass']:.4g} kg{tail}")
    return lines
