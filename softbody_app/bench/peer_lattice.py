"""Our Model's spring lattice in the flat arrays a peer engine takes (no peer imported here).

NVIDIA Newton's ``ModelBuilder`` and a hand-written Warp kernel both take particles
(position, velocity, mass) and springs as a flat index list ``[a0, b0, a1, b1, ...]`` with
a rest length, a stiffness and a damping each.  Building them from our ``Model`` (not from
a second lattice generator) is what makes every engine step the same system.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import build_model, load_preset


@dataclass(frozen=True)
class PeerLattice:
    """Particles and springs of one model, units m, kg, s, N (float64, copied)."""

    positions: np.ndarray       #: (N, 3) m, the model's initial positions
    velocities: np.ndarray      #: (N, 3) m/s
    mass: np.ndarray            #: (N,) kg
    spring_indices: np.ndarray  #: (2 S,) int32, ends of spring s at 2 s and 2 s + 1
    rest_length: np.ndarray     #: (S,) m
    stiffness: np.ndarray       #: (S,) N/m
    damping: np.ndarray         #: (S,) N s/m, on the ends' closing speed along the spring
    gravity: np.ndarray         #: (3,) m/s^2

    @property
    def num_particles(self) -> int:
        return self.positions.shape[0]

    @property
    def num_springs(self) -> int:
        return self.rest_length.shape[0]

    @property
    def ends(self) -> np.ndarray:
        """(S, 2) int32 view of the flat index list."""
        return self.spring_indices.reshape(-1, 2)


def peer_lattice(model) -> PeerLattice:
    """The flat arrays of ``model``'s particles and springs (colliders and contact left out)."""
    if model.num_particles >= np.iinfo(np.int32).max:
        raise ValueError("a peer's int32 spring indices cannot address this many particles")
    state = model.initial_state()
    return PeerLattice(
        positions=np.array(state.x, dtype=np.float64),
        velocities=np.array(state.v, dtype=np.float64),
        mass=np.array(model.mass, dtype=np.float64),
        spring_indices=np.ascontiguousarray(model.spring_ends, dtype=np.int32).reshape(-1),
        rest_length=np.array(model.rest_length, dtype=np.float64),
        stiffness=np.array(model.spring_stiffness, dtype=np.float64),
        damping=np.array(model.spring_damping, dtype=np.float64),
        gravity=np.array(model.gravity, dtype=np.float64))


def free_cube_model(n: int, damped: bool = False):
    """The ``free`` preset's spinning cube (no terrain, no gravity) with ``n`` particles per edge.

    ``damped`` keeps the default dampers instead of the preset's undamped springs.
    """
    values = {"body.n": n}
    if damped:
        values.update({f"springs.{kind}.damping": 60.0 for kind in ("structural", "shear", "bending")})
    return build_model(load_preset("free").with_values(values))


def spring_coloring(num_particles: int, ends: np.ndarray) -> list:
    """Particle groups (arrays of indices) with no spring inside a group, greedy in index order.

    Vertex block descent updates every particle of one group at once, so two ends of a
    spring must never share a group; a peer's own colouring sees only its triangles and
    tetrahedra, not springs.  Runs once per model.
    """
    ends = np.asarray(ends, dtype=np.int64).reshape(-1, 2)
    both = np.concatenate([ends, ends[:, ::-1]])
    order = np.argsort(both[:, 0], kind="stable")
    neighbours = both[order, 1]
    start = np.searchsorted(both[order, 0], np.arange(num_particles + 1))
    color = np.full(num_particles, -1, dtype=np.int64)
    for p in range(num_particles):
        taken = color[neighbours[start[p]:start[p + 1]]]
        used = np.zeros(taken.max(initial=-1) + 2, dtype=bool)
        used[taken[taken >= 0]] = True
        color[p] = int(np.argmin(used))
    return [np.flatnonzero(color == c) for c in range(int(color.max(initial=-1)) + 1)]
