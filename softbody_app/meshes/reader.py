"""The mesh reader the core's model builder calls for a ``shape = "mesh"`` body.

``build_model(scene, mesh_reader=None)`` cannot read files (the core is numpy, scipy and numba
only); importing ``softbody_app.meshes`` registers ``mesh_reader`` below as its default.
"""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from ..core.errors import SceneError
from .fill import MAX_GRID_POINTS, fill_lattice
from .surface import read_mesh, signed_volume


@functools.lru_cache(maxsize=16)
def _read_cached(path: str, mtime_ns: int, size: int):
    """``read_mesh``, once per file version: the GUI rebuilds a body at every resolution change."""
    vertices, faces = read_mesh(path)
    vertices.flags.writeable = False
    faces.flags.writeable = False
    return vertices, faces


def load_surface(path) -> tuple[np.ndarray, np.ndarray]:
    """``read_mesh(path)`` with a cache keyed by the file's modification time and size."""
    path = Path(path)
    try:
        stat = path.stat()
    except OSError:
        return read_mesh(path)  # its error names the file
    return _read_cached(str(path), stat.st_mtime_ns, stat.st_size)


def _scaled_surface(spec, path):
    """The file's surface times ``spec.scale``, its bounding box centred on the origin (m)."""
    vertices, faces = load_surface(path)
    scale = np.broadcast_to(np.asarray(getattr(spec, "scale", 1.0) or 1.0, dtype=float), (3,))
    if not (np.isfinite(scale).all() and (scale > 0).all()):
        raise SceneError(f"mesh file {path}: scale must be > 0 (got {spec.scale!r})")
    with np.errstate(over="ignore", invalid="ignore"):
        vertices = vertices * scale
        centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
        vertices = vertices - centre
    if not np.isfinite(vertices).all():
        raise SceneError(f"mesh file {path}: scale {spec.scale!r} makes a coordinate overflow float64; "
                         f"allowed: a scale that keeps the mesh finite")
    return vertices, faces


def mesh_extent(spec, path: str = "body") -> tuple[float, int]:
    """(volume m^3, lattice box points) of a mesh body from its surface alone: what
    ``core.preflight`` sizes the body by before any lattice is filled; ``SceneError`` naming
    ``path``.spacing where the box is beyond ``fill.MAX_GRID_POINTS``."""
    file = Path(spec.file)
    vertices, faces = _scaled_surface(spec, file)
    with np.errstate(over="ignore"):
        span = np.ptp(vertices, axis=0)
        counts = np.floor(span / spec.spacing + 1e-9) + 1.0
        points = float(np.prod(counts))
    if not points <= MAX_GRID_POINTS:
        across = "x".join(f"{v:.3g}" for v in span)
        raise SceneError(f"{path}.spacing: {spec.spacing:g} m over the mesh {file.name} ({across} m at "
                         f"scale {spec.scale:g}) makes a lattice box of {points:.3g} points, over "
                         f"{MAX_GRID_POINTS:.0e}; allowed: a larger spacing or a smaller scale")
    return enclosed_volume(vertices, faces, file), int(points)


def enclosed_volume(vertices, faces, file) -> float:
    """The volume (m^3) the closed surface encloses; ``SceneError`` where it encloses none
    (a flat closed box, a surface of collinear points) and no lattice could fill it."""
    with np.errstate(over="ignore"):
        span = np.ptp(vertices, axis=0)
    if not np.isfinite(span).all():
        raise SceneError(f"mesh file {file}: the mesh's extent overflows float64 (at its scale); "
                         f"allowed: a scale that keeps the mesh finite")
    size = float(span.max())
    thinnest = float(span.min())
    # in units of the mesh's size, so that neither 1e-200 nor 1e200 m under- or overflows;
    # a surface flat to rounding encloses only rounding error of its size cubed
    unit_volume = signed_volume(vertices / size, faces) if size > 0.0 else 0.0
    if not abs(unit_volume) > 1e-9 or thinnest == 0.0:
        axis = "xyz"[int(np.argmin(span))]
        raise SceneError(f"mesh file {file}: the surface encloses no volume (it is {thinnest:.3g} m "
                         f"across along {axis}); a mesh body needs a closed surface around a solid")
    with np.errstate(over="ignore"):
        return float(np.float64(unit_volume) * np.float64(size) ** 3)


def mesh_reader(spec):
    """``MeshFill`` of a mesh body: its lattice, and its surface to draw, in the body frame.

    Reads ``spec.file`` (STL, OBJ, PLY, VTK, VTP; the scene loader makes it absolute or
    relative to the working directory), multiplies the coordinates by ``spec.scale`` (file
    units -> m; a number or three per-axis factors) and moves the surface so that the CENTRE OF
    ITS BOUNDING BOX is the body frame's origin: the builder then places that point at
    ``spec.center`` (and rotates about it).  The lattice of ``spec.spacing`` m fills the
    surface (``fill_lattice``): lattice point c sits at ``origin + c * spacing`` in the body
    frame, and the returned ``vertices`` (V, 3) m and outward ``faces`` (F, 3) are in that
    same frame, ready for ``core.embedding.embed(vertices, lattice, spacing, origin)``;
``volume`` is the volume the surface encloses (m^3).
    """
    from ..core.bodies import MeshFill

    path = Path(spec.file)
    vertices, faces = _scaled_surface(spec, path)
    volume = enclosed_volume(vertices, faces, path)
    lattice, origin = fill_lattice(vertices, faces, spec.spacing, name=str(path))
    # the enclosed volume (m^3), not the particle count times h^3: a density body gets the
    # mass of the shape the user drew at any spacing
    return MeshFill(lattice=lattice, origin=origin, vertices=vertices, faces=np.array(faces),
                    volume=volume)
