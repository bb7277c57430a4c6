"""The mesh reader the core's model builder calls for a ``shape = "mesh"`` body.

``build_model(scene, mesh_reader=None)`` cannot read files (the core is numpy, scipy and numba
only); importing ``softbody_app.meshes`` registers ``mesh_reader`` below as its default.
"""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from ..core.errors import SceneError
from .fill import fill_lattice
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
    vertices, faces = load_surface(path)
    scale = np.broadcast_to(np.asarray(getattr(spec, "scale", 1.0) or 1.0, dtype=float), (3,))
    if not (np.isfinite(scale).all() and (scale > 0).all()):
        raise SceneError(f"mesh file {path}: scale must be > 0 (got {spec.scale!r})")
    vertices = vertices * scale
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    vertices = vertices - centre
    lattice, origin = fill_lattice(vertices, faces, spec.spacing, name=str(path))
    # the enclosed volume (m^3), not the particle count times h^3: a density body gets the
    # mass of the shape the user drew at any spacing
    return MeshFill(lattice=lattice, origin=origin, vertices=vertices, faces=np.array(faces),
                    volume=signed_volume(vertices, faces))
