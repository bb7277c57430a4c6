"""Per-particle quantities drawn on the cube: surface topology, vertex normals, strain, speed."""
from __future__ import annotations

import numpy as np


class BodyFields:
    """Precomputed index arrays for one model; methods are vectorized over particles/springs.

    Strain of a particle (dimensionless) = the mean, over all the springs attached to it
    (every built type: structural, shear, bending), of |l - r| / r, where l is the spring's
    current length and r its rest length.  A particle with no springs has strain 0.
    """

    def __init__(self, model):
        self.model = model
        quads = np.asarray(model.surface_quads)
        #: particle index of each surface vertex (the outer lattice particles)
        self.surface_ids, local = np.unique(quads, return_inverse=True)
        self.quads = local.reshape(quads.shape)
        ends = np.asarray(model.spring_ends)
        self.ends = ends
        self.rest_length = np.asarray(model.rest_length)
        n = model.num_particles
        self.spring_count = np.bincount(ends.ravel(), minlength=n).astype(float)

    def surface_points(self, x: np.ndarray) -> np.ndarray:
        return x[self.surface_ids]

    def vertex_normals(self, points: np.ndarray) -> np.ndarray:
        """Unit normals (P, 3) at surface vertices: sum of the area vectors of adjacent quads.

        The cross product of a quad's diagonals is twice its area vector, outward because
        the quads are outward oriented; weighting by area keeps the shading smooth.
        """
        q = self.quads
        area = np.cross(points[q[:, 2]] - points[q[:, 0]], points[q[:, 3]] - points[q[:, 1]])
        normals = np.zeros_like(points)
        for corner in range(4):
            np.add.at(normals, q[:, corner], area)
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        return normals / np.maximum(length, 1e-300)

    def strain(self, x: np.ndarray) -> np.ndarray:
        """(N,) mean relative length change |l - r| / r of each particle's springs."""
        if len(self.ends) == 0:
            return np.zeros(len(x))
        length = np.linalg.norm(x[self.ends[:, 0]] - x[self.ends[:, 1]], axis=1)
        per_spring = np.abs(length - self.rest_length) / self.rest_length
        total = np.bincount(self.ends[:, 0], per_spring, len(x)) + np.bincount(self.ends[:, 1], per_spring, len(x))
        return total / np.maximum(self.spring_count, 1.0)

    @staticmethod
    def speed(v: np.ndarray) -> np.ndarray:
        """(N,) |v| m/s."""
        return np.linalg.norm(v, axis=1)


def speed_range(model) -> tuple:
    """A fixed colour range (m/s) for speed: the fastest a particle can get from its start.

    Upper end = fastest initial particle speed + the free-fall speed sqrt(2 |g| h) over the
    drop h from the highest particle to the lowest collider point below the body (the whole
    body height if there is no collider), rounded up to a whole m/s.  Fixed so that colours
    mean the same in every frame of a video.
    """
    x = np.asarray(model.rest_positions)
    v0 = float(np.linalg.norm(model.initial_velocities, axis=1).max())
    g = float(np.linalg.norm(model.gravity))
    low = x[:, 1].min()
    for c in model.colliders:
        low = min(low, float(c.closest_point(x)[:, 1].min()))
    drop = max(x[:, 1].max() - low, 0.0)
    top = v0 + np.sqrt(2.0 * g * drop)
    return (0.0, float(max(1.0, np.ceil(top))))


#: fixed colour range of the strain |l - r| / r: 0 to 15 % stretch or squash
STRAIN_RANGE = (0.0, 0.15)
