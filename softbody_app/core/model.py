"""Model (built once, constant while stepping) and State (positions, velocities, time).

Following MuJoCo and Warp, everything an integrator reads but never writes lives in
``Model``; the few arrays that change every step live in ``State``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import bodies, lattice
from .colliders import Bowl, Plane, Sphere, terrain
from .embedding import embed
from .scene import Scene


@dataclass(frozen=True)
class ContactParameters:
    restitution: float = 0.8          #: e, normal coefficient of restitution
    friction: float = 0.3             #: mu, Coulomb coefficient
    tolerance: float = 0.01           #: m, contact distance and allowed penetration
    restitution_threshold: float = 0.5  #: m/s, slower approaches are inelastic


@dataclass(frozen=True, eq=False)
class Model:
    """Mass-spring bodies with their colliders.  Arrays are read-only.

    Units: m, kg, s, N.  Springs are stored flat: spring ``s`` joins particles
    ``spring_ends[s, 0]`` and ``spring_ends[s, 1]``.  Each body's particles are contiguous
    (``bodies[b].start:stop``, ``body`` per particle); springs never join two bodies.
    """

    n: int                       #: particles per edge of the first body (0 unless a cube)
    size: float                  #: m, edge length of the first body (its largest extent unless a cube)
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
    surface_quads: np.ndarray = None  #: (Q, 4) outward quads over the outer particles, all bodies
    bodies: tuple = ()           #: ``bodies.BodyInfo`` per body
    body: np.ndarray = None      #: (N,) int32 body of each particle
    body_contact: ContactParameters = None  #: contact between bodies
    surface_triangles: np.ndarray = None  #: (T, 3) the quads split, all bodies
    triangle_body: np.ndarray = None      #: (T,) int32 body of each triangle
    boundary_particles: np.ndarray = None  #: (B,) particles missing a structural neighbour, all bodies
    surface_edges: np.ndarray = None      #: (E, 2) int64 unique edges of surface_triangles (low, high)
    edge_body: np.ndarray = None          #: (E,) int64 body of each surface edge
    self_contact: bool = True             #: a body's surface also repels its own non-adjacent parts

    @property
    def num_bodies(self) -> int:
        return len(self.bodies)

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


def surface_edges_of(triangles) -> np.ndarray:
    """(E, 2) int64: the unique edges of (T, 3) triangles, each sorted (low, high), rows sorted."""
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    edges = np.sort(triangles[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    return np.unique(edges, axis=0).reshape(-1, 2)


def build_collider(spec):
    base = terrain(spec.type)
    if isinstance(base, Plane):
        return Plane(point=spec.point or base.point, normal=spec.normal or base.normal, size=base.size)
    if isinstance(base, Sphere):
        return Sphere(center=spec.center or base.center, radius=spec.radius or base.radius)
    return Bowl(center=spec.center or base.center, radius=spec.radius or base.radius)


def _body_springs(spec, coords, mass_per_particle, lay):
    """Ends (local), type codes, K and D of one body's springs."""
    material = bodies.material_coefficients(spec, lay) if spec.uses_material else None
    ends, kinds, stiffness, damping = [], [], [], []
    for code, name in enumerate(lattice.SPRING_TYPES):
        if material is None:
            params = getattr(spec.springs, name)
            k, d = params.stiffness, params.damping
        else:
            k, d = material
        if k == 0.0 and d == 0.0:
            continue  # a type with neither spring nor damper would only cost time
        for offset in lattice.SPRING_OFFSETS[name]:
            pairs = bodies.lattice_springs(coords, (offset,))
            share = np.ones(len(pairs)) if material is None else bodies.spring_cell_shares(coords, pairs, offset)
            held = share > 0.0  # a material spring in no complete cell holds no material
            ends.append(pairs[held])
            kinds.append(np.full(int(held.sum()), code, dtype=np.int8))
            stiffness.append(k * share[held])
            damping.append(d * share[held])
    if not ends:
        return (np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int8), np.zeros(0), np.zeros(0))
    return (np.concatenate(ends), np.concatenate(kinds), np.concatenate(stiffness), np.concatenate(damping))


def _embedding(lay, coords, start, x_local_of):
    """The drawn surface of a mesh or sphere body, carried by its lattice (None without one)."""
    if lay.vertices is None:
        return None
    local = (lay.vertices - lay.offset) / lay.spacing  # in lattice units
    cells, weights = embed(local, coords)
    return bodies.Embedding(x_local_of(lay.vertices), lay.faces, cells + start, weights)


def build_model(scene: Scene, mesh_reader=None) -> Model:
    """Build the constant model of a scene: lattices, springs, colliders, constants.

    ``mesh_reader`` fills mesh bodies (``bodies.MeshFill``); default: the one
    ``softbody_app.meshes`` installs."""
    positions, velocities, masses, infos = [], [], [], []
    ends, kinds, stiffness, damping, body_of = [], [], [], [], []
    start = 0
    extents = []
    for b, spec in enumerate(scene.bodies):
        path = f"bodies[{b}]"
        lay = bodies.layout(spec, path, mesh_reader)
        coords = lay.lattice
        extents.append(float(lay.extent))
        rotation = lattice.rotation_matrix(spec.rotation_axis, spec.rotation)
        center = np.asarray(spec.center, dtype=float)

        def placed(local, rotation=rotation, center=center):
            return center + np.asarray(local) @ rotation.T

        if spec.shape == "cube":  # the seed's arithmetic, so that a cube is bit for bit as before
            x = lattice.cube_positions(spec.n, spec.size, spec.center, rotation)
            quads = lattice.surface_quads(spec.n)
        else:
            x = placed(lay.offset + coords * lay.spacing)
            quads = bodies.lattice_surface_quads(coords)
        omega = np.asarray(spec.angular_velocity)
        v = np.asarray(spec.velocity) + np.cross(omega, x - center)
        m = bodies.particle_masses(spec, lay)
        e, k, ks, ds = _body_springs(spec, coords, m, lay)
        positions.append(x)
        velocities.append(v)
        masses.append(m)
        ends.append(e + start)
        kinds.append(k)
        stiffness.append(ks)
        damping.append(ds)
        body_of.append(np.full(len(x), b, dtype=np.int32))
        infos.append(bodies.BodyInfo(
            name=spec.name or f"body {b + 1}", shape=spec.shape, start=start, stop=start + len(x),
            lattice=_readonly(coords, np.int64), spacing=_readonly(lay.spacing),
            rotation=_readonly(rotation), origin=_readonly(placed(lay.offset)),
            surface_quads=_readonly(quads + start, np.int64),
            boundary=_readonly(bodies.boundary_particles(coords) + start, np.int64),
            volume=float(lay.volume), mass=float(m.sum()), color=spec.color,
            embedding=_embedding(lay, coords, start, placed)))
        start += len(x)

    ends = np.concatenate(ends)
    kinds, stiffness, damping = map(np.concatenate, (kinds, stiffness, damping))
    if len(ends):
        # springs in order of their ends, so that the per-spring kernels sweep memory once
        # (gathers of x, scatters of forces and Hessian blocks) instead of once per direction
        order = np.lexsort((ends[:, 1], ends[:, 0]))
        ends, kinds, stiffness, damping = ends[order], kinds[order], stiffness[order], damping[order]
    x = np.concatenate(positions)
    rest_length = np.linalg.norm(x[ends[:, 0]] - x[ends[:, 1]], axis=1)
    quads = np.concatenate([info.surface_quads for info in infos])
    triangles = [info.surface_triangles for info in infos]
    first = scene.bodies[0]
    all_triangles = np.concatenate(triangles)
    edges = surface_edges_of(all_triangles)
    body_index = np.concatenate(body_of)

    c = scene.contact
    bc = scene.body_contact
    contact = ContactParameters(c.restitution, c.friction, c.tolerance, c.restitution_threshold)
    body_contact = ContactParameters(
        c.restitution if bc.restitution is None else bc.restitution,
        c.friction if bc.friction is None else bc.friction, c.tolerance, c.restitution_threshold)
    return Model(
        n=first.n if first.shape == "cube" else 0,
        size=first.size if first.shape == "cube" else extents[0],
        rest_positions=_readonly(x),
        initial_velocities=_readonly(np.concatenate(velocities)),
        mass=_readonly(np.concatenate(masses)),
        spring_ends=_readonly(ends, np.int64),
        rest_length=_readonly(rest_length),
        spring_stiffness=_readonly(stiffness),
        spring_damping=_readonly(damping),
        spring_type=_readonly(kinds, np.int8),
        gravity=_readonly(scene.world.gravity),
        colliders=tuple(build_collider(s) for s in scene.colliders),
        contact=contact,
        surface_quads=_readonly(quads, np.int64),
        bodies=tuple(infos),
        body=_readonly(body_index, np.int32),
        body_contact=body_contact,
        surface_triangles=_readonly(all_triangles, np.int64),
        triangle_body=_readonly(np.concatenate([np.full(len(t), b, dtype=np.int32)
                                                for b, t in enumerate(triangles)]), np.int32),
        boundary_particles=_readonly(np.concatenate([info.boundary for info in infos]), np.int64),
        surface_edges=_readonly(edges, np.int64),
        edge_body=_readonly(body_index[edges[:, 0]], np.int64),
        self_contact=bool(bc.self_contact),
    )
