"""What is drawn of one body: its lattice faces (cube, box) or its own mesh carried by the lattice.

A body whose ``BodyInfo.embedding`` is set (a mesh or sphere body) is drawn as that surface,
each vertex moved trilinearly with its lattice cell (``core.embedding``), so the user sees the
shape they gave, not the voxel steps of the lattice.  Any other body is drawn as the outward
boundary quads of its complete lattice cells, vertices on the particles.  Per-particle fields
(strain, speed) are carried to the drawn vertices the same way as the positions.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: body colours in scene order where a body sets none; the first is the jelly red of one cube
PALETTE = ("#e0474c", "#f0a12e", "#7a5cc9", "#2aa198", "#e86fb0", "#6fae3a", "#3f7fd1", "#a8552f")


@dataclass(frozen=True)
class _LegacyBody:
    """A model from before multi-body scenes: one cube drawn by its quads."""
    surface_quads: np.ndarray
    name: str = "body"
    shape: str = "cube"
    embedding: object = None
    color: object = None


def model_bodies(model) -> tuple:
    """The model's ``BodyInfo`` tuple, or one cube body for a model without ``bodies``."""
    bodies = getattr(model, "bodies", None)
    if bodies:
        return tuple(bodies)
    return (_LegacyBody(np.asarray(model.surface_quads)),)


def body_color(body, index: int):
    """The body's own colour (``BodyInfo.color``) where set, else the palette's ``index``-th."""
    color = getattr(body, "color", None)
    if color is not None and not (isinstance(color, str) and not color.strip()):
        return tuple(color) if not isinstance(color, str) else color
    return PALETTE[index % len(PALETTE)]


class BodySurface:
    """The drawn surface of one body: vertex positions, normals and fields from particle arrays.

    ``faces`` is VTK's flat connectivity (quads ``[4, a, b, c, d, ...]`` or triangles
    ``[3, a, b, c, ...]``) over the drawn vertices; methods are vectorized and index arrays
    are built once here.
    """

    def __init__(self, body, index: int = 0):
        self.body = body
        self.index = index
        self.name = getattr(body, "name", f"body {index}")
        embedding = getattr(body, "embedding", None)
        self.embedded = embedding is not None
        if self.embedded:
            self.cells = np.asarray(embedding.cells, dtype=np.int64)
            self.weights = np.asarray(embedding.weights, dtype=float)
            self.polygons = np.asarray(embedding.faces, dtype=np.int64).reshape(-1, 3)
            #: particles the drawn surface depends on (for bounds and picking)
            self.particle_ids = np.unique(self.cells[self.weights != 0.0])
        else:
            quads = np.asarray(body.surface_quads, dtype=np.int64).reshape(-1, 4)
            #: particle index of each drawn vertex (the body's outer lattice particles)
            self.particle_ids, local = np.unique(quads, return_inverse=True)
            self.polygons = local.reshape(quads.shape)
        corners = self.polygons.shape[1]
        self.faces = np.hstack([np.full((len(self.polygons), 1), corners), self.polygons]).ravel()

    @property
    def num_vertices(self) -> int:
        return len(self.cells) if self.embedded else len(self.particle_ids)

    def points(self, x: np.ndarray) -> np.ndarray:
        """Drawn vertices (P, 3) m for particle positions x (N, 3) m."""
        if self.embedded:
            return np.einsum("vk,vkd->vd", self.weights, x[self.cells])
        return x[self.particle_ids]

    def values(self, per_particle: np.ndarray) -> np.ndarray:
        """A per-particle field (N,) at the drawn vertices (P,), carried like the positions."""
        if self.embedded:
            return np.einsum("vk,vk->v", self.weights, per_particle[self.cells])
        return per_particle[self.particle_ids]

    def vertex_normals(self, points: np.ndarray) -> np.ndarray:
        """Unit normals (P, 3): the sum of the area vectors of the faces at each vertex.

        A quad's area vector is half the cross product of its diagonals, a triangle's half
        that of two edges; both outward because the faces are outward oriented, and the
        common factor 1/2 drops out.
        """
        p = self.polygons
        if p.shape[1] == 4:
            area = np.cross(points[p[:, 2]] - points[p[:, 0]], points[p[:, 3]] - points[p[:, 1]])
        else:
            area = np.cross(points[p[:, 1]] - points[p[:, 0]], points[p[:, 2]] - points[p[:, 0]])
        normals = np.zeros_like(points)
        for corner in range(p.shape[1]):
            np.add.at(normals, p[:, corner], area)
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        return normals / np.maximum(length, 1e-300)
