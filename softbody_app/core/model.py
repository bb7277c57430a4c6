"""Model (built once, constant while stepping) and State (positions, velocities, time).

Following MuJoCo and Warp, everything an integrator reads but never writes lives in
``Model``; the few arrays that change every step live in ``State``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import lattice
from .colliders import Bowl, Plane, Sphere, terrain
from .scene import Scene


@dataclass(frozen=True)
class ContactParameters:
    restitution: float = 0.8          #: e, normal coefficient of restitution
    friction: float = 0.3             #: mu, Coulomb coefficient
    tolerance: float = 0.01           #: m, contact distance and allowed penetration
    restitution_threshold: float = 0.5  #: m/s, slower approaches are inelastic


@dataclass(frozen=True, eq=False)
class Model:
    """A mass-spring body with its colliders.  Arrays are read-only.

    Units: m, kg, s, N.  Springs are stored flat: spring ``s`` joins particles
    ``spring_ends[s, 0]`` and ``spring_ends[s, 1]``.
    """

    n: int                       #: particles per edge
    size: float                  #: m, edge length
    rest_positions: np.ndarray   #: (N, 3) m, the undeformed (rotated, placed) lattice
    initial_velocities: np.ndarray  #: (N, 3) m/s
    mass: np.ndarray             #: (N,) kg
    spring_ends: np.ndarray      #: (S, 2) int64
    rest_length: np.ndarray      #: (S,) m
    spring_stiffness: np.ndarray  #: (S,) N/m
    spring_damping: np.ndarray   #: (S,) N s/m
    spring_type: np.ndarray      #: (S,) int8, index into lattice.SPRING_TYPES
    gravity: np.ndarray          #: (3,) m/s^2
    colliders: tuple = ()
    contact: ContactParameters = field(default_factory=ContactParameters)
    surface_quads: np.ndarray = None  #: (Q, 4) outward quads over the outer particles

    @property
    def num_particles(self) -> int:
        return self.rest_positions.shape[0]

    @property
    def num_springs(self) -> int:
        return self.spring_ends.shape[0]

    def springs_of_type(self, name: str) -> np.ndarray:
        """End indices (S_t, 2) of the springs of one type (empty if not built)."""
        return self.spring_ends[self.spring_type == lattice.SPRING_TYPES.index(name)]

    def initial_state(self) -> "State":
        return State(self.rest_positions.copy(), self.initial_velocities.copy(), 0.0)


@dataclass
class State:
    """The mutable part: positions x (N, 3) m, velocities v (N, 3) m/s, time t s."""

    x: np.ndarray
    v: np.ndarray
    t: float = 0.0

    def copy(self) -> "State":
        return State(self.x.copy(), self.v.copy(), self.t)


def _readonly(array, dtype=float):
    array = np.ascontiguousarray(array, dtype=dtype)
    array.flags.writeable = False
    return array


def build_collider(spec):
    base = terrain(spec.type)
    if isinstance(base, Plane):
        return Plane(point=spec.point or base.point, normal=spec.normal or base.normal, size=base.size)
    if isinstance(base, Sphere):
        return Sphere(center=spec.center or base.center, radius=spec.radius or base.radius)
    return Bowl(center=spec.center or base.center, radius=spec.radius or base.radius)


def build_model(scene: Scene) -> Model:
    """Build the constant model of a scene: lattice, springs, colliders, constants."""
    body = scene.body
    n = body.n
    rotation = lattice.rotation_matrix(body.rotation_axis, body.rotation)
    x = lattice.cube_positions(n, body.size, body.center, rotation)
    omega = np.asarray(body.angular_velocity)
    v = np.asarray(body.velocity) + np.cross(omega, x - np.asarray(body.center))

    ends, kinds, stiffness, damping = [], [], [], []
    for code, name in enumerate(lattice.SPRING_TYPES):
        params = getattr(scene.springs, name)
        if params.stiffness == 0.0 and params.damping == 0.0:
            continue  # a type with neither spring nor damper would only cost time
        pairs = lattice.spring_pairs(n, lattice.SPRING_OFFSETS[name])
        ends.append(pairs)
        kinds.append(np.full(len(pairs), code, dtype=np.int8))
        stiffness.append(np.full(len(pairs), params.stiffness))
        damping.append(np.full(len(pairs), params.damping))
    if ends:
        ends = np.concatenate(ends)
        kinds, stiffness, damping = map(np.concatenate, (kinds, stiffness, damping))
        # springs in order of their ends, so that the per-spring kernels sweep memory once
        # (gathers of x, scatters of forces and Hessian blocks) instead of once per direction
        order = np.lexsort((ends[:, 1], ends[:, 0]))
        ends, kinds, stiffness, damping = ends[order], kinds[order], stiffness[order], damping[order]
    else:
        ends = np.zeros((0, 2), dtype=np.int64)
        kinds = np.zeros(0, dtype=np.int8)
        stiffness = damping = np.zeros(0)
    rest_length = np.linalg.norm(x[ends[:, 0]] - x[ends[:, 1]], axis=1)

    c = scene.contact
    return Model(
        n=n,
        size=body.size,
        rest_positions=_readonly(x),
        initial_velocities=_readonly(v),
        mass=_readonly(np.full(n ** 3, body.mass)),
        spring_ends=_readonly(ends, np.int64),
        rest_length=_readonly(rest_length),
        spring_stiffness=_readonly(stiffness),
        spring_damping=_readonly(damping),
        spring_type=_readonly(kinds, np.int8),
        gravity=_readonly(scene.world.gravity),
        colliders=tuple(build_collider(s) for s in scene.colliders),
        contact=ContactParameters(c.restitution, c.friction, c.tolerance, c.restitution_threshold),
        surface_quads=_readonly(lattice.surface_quads(n), np.int64),
    )
