"""Meshes of the colliders, built from the physics objects' own fields so that what is drawn
is exactly what the particles collide with (a test checks the signed distances)."""
from __future__ import annotations

import numpy as np
import pyvista as pv

from ..core.colliders import Bowl, Plane, Sphere

#: drawn grid cell of a plane, m: 1 m squares give a sense of scale and of sliding motion
PLANE_CELL = 1.0


def plane_mesh(plane: Plane) -> pv.PolyData:
    """The square ``plane.size`` x ``plane.size`` (m) centred on ``plane.point``, normal ``plane.normal``."""
    cells = max(1, int(round(plane.size / PLANE_CELL)))
    return pv.Plane(center=plane.point, direction=plane.normal, i_size=plane.size, j_size=plane.size,
                    i_resolution=cells, j_resolution=cells)


def sphere_mesh(sphere: Sphere) -> pv.PolyData:
    """The ball's surface: points at exactly ``sphere.radius`` (m) from ``sphere.center``."""
    return pv.Sphere(radius=sphere.radius, center=sphere.center, theta_resolution=72, phi_resolution=48)


def bowl_mesh(bowl: Bowl) -> pv.PolyData:
    """The lower half of the sphere of ``bowl.radius`` (m) around ``bowl.center``, open on top.

    ``phi`` is measured from the +y pole, so phi in [90, 180] degrees is the part with
    y <= centre y: the part of the shell the physics collides with (``Bowl.signed_distance``).
    """
    return pv.Sphere(radius=bowl.radius, center=bowl.center, direction=(0.0, 1.0, 0.0),
                     theta_resolution=96, phi_resolution=48, start_phi=90.0, end_phi=180.0)


def bowl_rim(bowl: Bowl, points: int = 192) -> pv.PolyData:
    """The bowl's rim: the circle of ``bowl.radius`` (m) in the horizontal plane through the centre."""
    angle = np.linspace(0.0, 2.0 * np.pi, points, endpoint=False)
    c = np.asarray(bowl.center, dtype=float)
    ring = np.column_stack([c[0] + bowl.radius * np.cos(angle), np.full(points, c[1]),
                            c[2] + bowl.radius * np.sin(angle)])
    lines = np.concatenate([[points + 1], np.arange(points), [0]])
    return pv.PolyData(ring, lines=lines)


def collider_mesh(collider) -> pv.PolyData:
    if isinstance(collider, Plane):
        return plane_mesh(collider)
    if isinstance(collider, Sphere):
        return sphere_mesh(collider)
    if isinstance(collider, Bowl):
        return bowl_mesh(collider)
    raise TypeError(f"no mesh for collider {collider!r}")


def collider_bounds(collider, near: np.ndarray) -> np.ndarray:
    """A box (2, 3) m around the part of ``collider`` that matters for a body at points ``near``.

    A plane is 60 m wide but only the patch under the body is action, so it contributes the
    body's points projected onto it; spheres and bowls contribute their whole extent.
    """
    if isinstance(collider, Plane):
        foot = collider.closest_point(near)
        return np.array([foot.min(axis=0), foot.max(axis=0)])
    c = np.asarray(collider.center, dtype=float)
    r = collider.radius
    lo, hi = c - r, c + r
    if isinstance(collider, Bowl):
        hi = hi.copy()
        hi[1] = c[1]  # open on top: the rim is the highest part
    return np.array([lo, hi])
