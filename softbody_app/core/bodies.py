"""Bodies of any shape as particle lattices: which lattice points exist, their springs,
their surface, and the material that gives their masses and spring coefficients.

Every body is a set of points of a regular lattice (spacing ``h`` per axis) in its own
frame: the whole n^3 block for a cube, a box of nx x ny x nz, the points inside a sphere or
inside a closed mesh.  Springs join the cube's neighbours (``lattice.SPRING_OFFSETS``) where
both ends exist.  The surface is made of the outer faces of the lattice cells whose eight
corners all exist.  Material: per-particle mass and per-spring K and D (the seed's way), or
density, Young's modulus and a damping ratio, from which masses and coefficients follow for
any spacing (docs/bodies.md derives them).  Runs once per model, never per step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import lattice
from .errors import SceneError

#: The reference jelly (the seed's cube: 10^3 particles of 1 kg on a 4 m edge, every spring
#: K = 2000 N/m, D = 60 N s/m), the default material of a body given by density.
REFERENCE_N, REFERENCE_SIZE, REFERENCE_MASS = 10, 4.0, 1.0
REFERENCE_STIFFNESS, REFERENCE_DAMPING = 2000.0, 60.0

#: Young's modulus of the cubic spring lattice along a lattice axis, per K / h, with every
#: spring type at the same K: C11 = 25/3, C12 = 7/3 (in K / h), E = (C11 - C12)(C11 + 2 C12)
#: / (C11 + C12) = 7.3125 (docs/bodies.md).
LATTICE_MODULUS_PER_STIFFNESS = 7.3125

REFERENCE_DENSITY = REFERENCE_MASS * REFERENCE_N ** 3 / REFERENCE_SIZE ** 3          # kg/m^3
REFERENCE_SPACING = REFERENCE_SIZE / (REFERENCE_N - 1)
REFERENCE_YOUNGS_MODULUS = LATTICE_MODULUS_PER_STIFFNESS * REFERENCE_STIFFNESS / REFERENCE_SPACING  # Pa


def slowest_frequency_estimate(youngs_modulus, density, extent):
    """rad/s: the half-wave frequency pi c / L of a rod of length L = ``extent`` (m), wave
    speed c = sqrt(E / rho): the scale of a body's slowest vibration, used to turn a damping
    ratio into the dampers' time constant."""
    return math.pi * math.sqrt(youngs_modulus / density) / extent


#: The reference dampers as a damping ratio: D / K = 2 zeta / omega at the reference cube.
REFERENCE_DAMPING_RATIO = 0.5 * (REFERENCE_DAMPING / REFERENCE_STIFFNESS) * slowest_frequency_estimate(
    REFERENCE_YOUNGS_MODULUS, REFERENCE_DENSITY, REFERENCE_SIZE)

_default_mesh_reader = None
_default_mesh_extent = None


def set_default_mesh_reader(reader, extent=None) -> None:
    """Install the function that turns a mesh body's spec into a ``MeshFill`` (the core
    cannot read mesh files; ``softbody_app.meshes`` installs its reader on import), and
    ``extent(spec, path)`` -> (enclosed volume m^3, lattice box points) that sizes a mesh
    body from its surface alone, before any lattice is filled."""
    global _default_mesh_reader, _default_mesh_extent
    _default_mesh_reader = reader
    _default_mesh_extent = extent


def mesh_extent(spec, path: str):
    """(volume m^3, lattice box points) of a mesh body from its surface, or None where no
    sizer is installed."""
    return None if _default_mesh_extent is None else _default_mesh_extent(spec, path)


@dataclass(frozen=True)
class MeshFill:
    """A closed surface filled with lattice points, in the body frame (m).

    Lattice point c (int triple >= 0) lies at ``origin + c * spacing``; ``vertices`` and
    ``faces`` are the surface to draw; ``volume`` the enclosed volume (m^3) or None."""
    lattice: np.ndarray
    origin: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    volume: float | None = None


@dataclass(frozen=True, eq=False)
class Embedding:
    """A drawn surface carried by the lattice: vertex = sum_k weights[:, k] * x[cells[:, k]]."""
    vertices: np.ndarray   #: (V, 3) m, rest positions
    faces: np.ndarray      #: (F, 3) vertex indices
    cells: np.ndarray      #: (V, 8) global particle indices
    weights: np.ndarray    #: (V, 8) trilinear weights, each row summing to 1

    def positions(self, x: np.ndarray) -> np.ndarray:
        return np.einsum("vk,vkd->vd", self.weights, x[self.cells])


@dataclass(frozen=True, eq=False)
class BodyInfo:
    """One body of a model: its particles ``start:stop`` and its lattice and surface."""
    name: str
    shape: str
    start: int
    stop: int
    lattice: np.ndarray          #: (M, 3) int64 lattice coordinates
    spacing: np.ndarray          #: (3,) m along the body's local axes
    rotation: np.ndarray         #: (3, 3) body frame to world
    origin: np.ndarray           #: (3,) m, world position of lattice point (0, 0, 0)
    surface_quads: np.ndarray    #: (Q, 4) global particle indices, outward
    boundary: np.ndarray         #: (B,) global indices of particles missing a structural neighbour
    volume: float                #: m^3
    mass: float                  #: kg
    color: str | None = None
    embedding: Embedding | None = None

    @property
    def num_particles(self) -> int:
        return self.stop - self.start

    @property
    def surface_triangles(self) -> np.ndarray:
        return quads_to_triangles(self.surface_quads)


def quads_to_triangles(quads: np.ndarray) -> np.ndarray:
    """Each quad (a, b, c, d) as the triangles (a, b, c) and (a, c, d), keeping orientation."""
    quads = np.asarray(quads, dtype=np.int64).reshape(-1, 4)
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]).reshape(-1, 3) if len(quads) else \
        np.zeros((0, 3), dtype=np.int64)


# --- lattices of the shapes ------------------------------------------------------------------
def _block(dims) -> np.ndarray:
    """All lattice points of a dims[0] x dims[1] x dims[2] block, in flat (a, b, c) order."""
    grid = np.meshgrid(*(np.arange(d) for d in dims), indexing="ij")
    return np.stack(grid, axis=-1).reshape(-1, 3).astype(np.int64)


def sphere_lattice(radius: float, spacing: float) -> np.ndarray:
    """Lattice points (>= 0) within ``radius`` of the centre point k (k h <= r), h = spacing."""
    k = int(math.floor(radius / spacing + 1e-9))
    c = _block((2 * k + 1,) * 3)
    inside = np.sum(((c - k) * spacing) ** 2, axis=1) <= radius * radius * (1.0 + 1e-9)
    return c[inside]


def _index_grid(coords: np.ndarray, pad: int = 2):
    """A dense grid of particle indices (-1 where no particle), offset by ``pad``."""
    shape = coords.max(axis=0) + 1 + 2 * pad
    grid = np.full(shape, -1, dtype=np.int64)
    grid[tuple((coords + pad).T)] = np.arange(len(coords))
    return grid


def lattice_springs(coords: np.ndarray, offsets) -> np.ndarray:
    """End indices (S, 2) of the pairs (p, p + offset) of existing points, per offset in turn."""
    grid = _index_grid(coords)
    pairs = []
    for off in offsets:
        other = grid[tuple((coords + 2 + np.asarray(off)).T)]
        have = other >= 0
        pairs.append(np.stack([np.flatnonzero(have), other[have]], axis=1))
    return np.concatenate(pairs).astype(np.int64) if pairs else np.zeros((0, 2), dtype=np.int64)


def lattice_spring_count(coords: np.ndarray, offsets) -> int:
    """How many pairs (p, p + offset) of existing points ``lattice_springs`` would build,
    counted on a boolean grid without building them (a byte per lattice box point)."""
    occupied = np.zeros(tuple(coords.max(axis=0) + 5), dtype=bool)
    occupied[tuple((coords + 2).T)] = True
    return sum(int(np.count_nonzero(occupied[tuple((coords + 2 + np.asarray(off)).T)])) for off in offsets)


def complete_cells(coords: np.ndarray, grid=None) -> np.ndarray:
    """Lower corners (C, 3) of the lattice cells whose eight corners all exist."""
    grid = _index_grid(coords) if grid is None else grid
    corners = np.array([(i, j, k) for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    corner_ids = grid[tuple((coords[:, None, :] + 2 + corners[None]).transpose(2, 0, 1))]
    return coords[np.all(corner_ids >= 0, axis=1)]


def lattice_surface_quads(coords: np.ndarray) -> np.ndarray:
    """Outward quads (local indices) over the faces of complete cells that no other complete
    cell shares, counter-clockwise seen from outside (as ``lattice.surface_quads``)."""
    grid = _index_grid(coords)
    cells = complete_cells(coords, grid)
    full = np.zeros(grid.shape, dtype=bool)
    full[tuple((cells + 2).T)] = True
    quads = []
    for axis, ua, wa in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        e = np.zeros(3, dtype=np.int64)
        e[axis] = 1
        for side in (1, 0):  # the cell's face at +axis, then at -axis
            neighbour = cells + 2 + (e if side else -e)
            open_face = ~full[tuple(neighbour.T)]
            base = cells[open_face] + side * e
            quad = []
            for du, dw in ((0, 0), (1, 0), (1, 1), (0, 1)):
                step = np.zeros(3, dtype=np.int64)
                step[ua], step[wa] = du, dw
                quad.append(grid[tuple((base + 2 + step).T)])
            quad = np.stack(quad, axis=1)
            quads.append(quad if side else quad[:, ::-1])
    return np.concatenate(quads).astype(np.int64)


def boundary_particles(coords: np.ndarray) -> np.ndarray:
    """Local indices of the points that miss at least one of their six structural neighbours."""
    grid = _index_grid(coords)
    missing = np.zeros(len(coords), dtype=bool)
    for axis in range(3):
        for sign in (1, -1):
            off = np.zeros(3, dtype=np.int64)
            off[axis] = sign
            missing |= grid[tuple((coords + 2 + off).T)] < 0
    return np.flatnonzero(missing)


def uv_sphere(radius: float, rings: int = 24, segments: int = 48):
    """A closed triangulated sphere (vertices (V, 3), faces (F, 3)), outward, centred at 0."""
    theta = np.linspace(0.0, np.pi, rings + 1)[1:-1]
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], axis=-1).reshape(-1, 3)
    vertices = radius * np.concatenate([[[0.0, 1.0, 0.0]], ring, [[0.0, -1.0, 0.0]]])
    faces = []
    top, bottom = 0, len(vertices) - 1
    idx = 1 + np.arange((rings - 1) * segments).reshape(rings - 1, segments)
    nxt = np.roll(idx, -1, axis=1)
    faces.append(np.stack([np.full(segments, top), nxt[0], idx[0]], axis=1))
    for r in range(rings - 2):
        faces.append(np.stack([idx[r], nxt[r], nxt[r + 1]], axis=1))
        faces.append(np.stack([idx[r], nxt[r + 1], idx[r + 1]], axis=1))
    faces.append(np.stack([np.full(segments, bottom), idx[-1], nxt[-1]], axis=1))
    return vertices, np.concatenate(faces).astype(np.int64)


# --- one body's lattice, placed --------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Layout:
    """A body's lattice in its frame: point c at ``offset + c * spacing`` (m), before the
    rotation about and the move to the body's centre; the surface to draw in the same frame."""
    lattice: np.ndarray
    spacing: np.ndarray
    offset: np.ndarray
    volume: float
    extent: float                         #: m, the largest side of the lattice's bounding box
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None


def layout(spec, path: str, mesh_reader=None) -> Layout:
    """The lattice of one body spec (``scene.Body``); ``path`` names it in errors."""
    if spec.shape == "cube":
        h = spec.size / (spec.n - 1)
        return Layout(_block((spec.n,) * 3), np.full(3, h), np.full(3, -spec.size / 2.0),
                      spec.size ** 3, spec.size)
    if spec.shape == "box":
        dims = np.asarray(spec.dims)
        size = np.asarray(spec.size, dtype=float)
        return Layout(_block(dims), size / (dims - 1), -size / 2.0, float(np.prod(size)), float(size.max()))
    if spec.shape == "sphere":
        h = spec.spacing or spec.radius / 4.5
        coords = _material_lattice(sphere_lattice(spec.radius, h))
        if len(coords) < 8:
            raise SceneError(f"{path}.spacing: {h:g} m leaves no lattice inside the sphere of radius "
                             f"{spec.radius:g} m (allowed: spacing below the radius)")
        k = int(math.floor(spec.radius / h + 1e-9))
        vertices, faces = uv_sphere(spec.radius)
        return Layout(coords, np.full(3, h), np.full(3, -k * h), 4.0 / 3.0 * math.pi * spec.radius ** 3,
                      2.0 * spec.radius, vertices, faces)
    reader = mesh_reader or _default_mesh_reader
    if reader is None:
        raise SceneError(f"{path}.file: reading mesh files needs softbody_app.meshes "
                         f"(import it, or pass build_model a mesh_reader)")
    fill = reader(spec)
    coords = _material_lattice(np.asarray(fill.lattice, dtype=np.int64))
    if len(coords) < 8:
        raise SceneError(f"{path}.spacing: {spec.spacing:g} m leaves no complete lattice cell inside "
                         f"{spec.file} (allowed: a spacing small enough for the mesh)")
    h = np.full(3, spec.spacing)
    volume = fill.volume if fill.volume is not None else len(coords) * spec.spacing ** 3
    extent = float(np.ptp(np.asarray(fill.vertices), axis=0).max())
    return Layout(coords, h, np.asarray(fill.origin, dtype=float), float(volume), extent,
                  np.asarray(fill.vertices, dtype=float), np.asarray(fill.faces, dtype=np.int64))


def _complete_grid(coords: np.ndarray):
    """Boolean grid (offset by 2) of the complete cells, by their lower corner."""
    grid = _index_grid(coords)
    full = np.zeros(grid.shape, dtype=bool)
    full[tuple((complete_cells(coords, grid) + 2).T)] = True
    return full


def cell_shares(coords: np.ndarray) -> np.ndarray:
    """Each point's share of the lattice's volume in cells: complete cells at its corner / 8."""
    full = _complete_grid(coords)
    share = np.zeros(len(coords))
    for corner in np.ndindex(2, 2, 2):
        share += full[tuple((coords + 2 - np.asarray(corner)).T)]
    return share / 8.0


def spring_cell_shares(coords: np.ndarray, pairs: np.ndarray, offset) -> np.ndarray:
    """Each spring's share of the cells it crosses: the complete cells that hold it over the
    cells that could (4 for a lattice edge, 2 for a face diagonal, 1 for a body diagonal; a
    bending spring is two edges), so that a spring on the surface carries its part of the
    material, as an assembly over cells does."""
    full = _complete_grid(coords)
    offset = np.asarray(offset)
    unit = np.sign(offset)
    pieces = int(np.abs(offset).max())
    free_axes = [a for a in range(3) if offset[a] == 0]
    held = np.zeros(len(pairs))
    count = 0
    for piece in range(pieces):
        start = coords[pairs[:, 0]] + piece * unit
        base = start + np.minimum(unit, 0)
        for shift in np.ndindex(*(2,) * len(free_axes)):
            corner = base.copy()
            for a, sh in zip(free_axes, shift):
                corner[:, a] -= sh
            held += full[tuple((corner + 2).T)]
            count += 1
    return held / count


def _material_lattice(coords: np.ndarray) -> np.ndarray:
    """The points of a filled shape that lie in at least one complete cell (a point in none
    would be a particle with no volume and no cell to hold it)."""
    return coords[cell_shares(coords) > 0.0]


def particle_masses(spec, lay: Layout) -> np.ndarray:
    """kg per particle: the spec's mass, or density times the particle's share of the cells,
    scaled so that the body's mass is density times its volume."""
    if not spec.uses_material:
        return np.full(len(lay.lattice), spec.particle_mass)
    density = spec.density if spec.density is not None else REFERENCE_DENSITY
    share = cell_shares(lay.lattice)
    return density * lay.volume * share / share.sum()


def material_coefficients(spec, lay: Layout) -> tuple[float, float]:
    """(K in N/m, D in N s/m) of a material body's springs inside the body (a surface spring
    gets its share of the cells, ``spring_cell_shares``).

    K = E h / LATTICE_MODULUS_PER_STIFFNESS (h the geometric mean spacing): K grows as the
    spacing, masses as its cube, so h^2 K / m and the slowest frequency keep.  D = beta K with
    beta = 2 zeta / omega (omega: ``slowest_frequency_estimate``), the same for every spacing."""
    youngs = spec.youngs_modulus if spec.youngs_modulus is not None else REFERENCE_YOUNGS_MODULUS
    density = spec.density if spec.density is not None else REFERENCE_DENSITY
    zeta = spec.damping_ratio if spec.damping_ratio is not None else REFERENCE_DAMPING_RATIO
    h = float(np.prod(lay.spacing)) ** (1.0 / 3.0)
    stiffness = youngs * h / LATTICE_MODULUS_PER_STIFFNESS
    beta = 2.0 * zeta / slowest_frequency_estimate(youngs, density, lay.extent)
    return stiffness, beta * stiffness
