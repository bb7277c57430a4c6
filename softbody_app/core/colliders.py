"""Static colliders: the terrains the cube lands on.

Each collider gives a signed distance ``phi`` (m, positive in free space), the unit
normal pointing into free space and the closest surface point, all vectorized over
particles and all from ``collider_geometry``, the functions the compiled contact loops
use.  Where a collider does not apply (above the bowl's rim), ``phi`` is +inf.
``signed_distance(x, x0)`` may be given the positions at the start of the step, so
that a thin collider (the bowl's shell) still catches a particle that crossed it
within one step, however far it went.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import collider_geometry as geometry
from .collider_geometry import BOWL, PLANE, SPHERE


def _unit(vector) -> np.ndarray:
    vector = np.asarray(vector, dtype=float)
    return vector / np.linalg.norm(vector)


class _Geometry:
    """Distance, normal and closest point from ``collider_geometry``, by the collider's kernel."""

    def signed_distance(self, x: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """(N,) m, positive in free space, +inf where the collider does not apply."""
        return geometry.signed_distances(*self.kernel, x, x0)

    def normals(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) unit normals into free space (+y for a point exactly at a centre)."""
        return geometry.normals(*self.kernel, x)

    def closest_point(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) m, the closest points of the surface."""
        return geometry.closest_points(*self.kernel, x)


@dataclass(frozen=True)
class Plane(_Geometry):
    """Half-space ``(x - point) . normal >= 0``; ``size`` (m) is only how large it is drawn."""

    point: tuple
    normal: tuple
    size: float = 60.0
    kind: str = "plane"

    def __post_init__(self):
        object.__setattr__(self, "normal", tuple(_unit(self.normal)))

    @cached_property
    def kernel(self):
        """(kind, parameters) for the compiled contact loops (``contact_kernels``)."""
        return PLANE, np.array([*self.point, *self.normal], dtype=float)


@dataclass(frozen=True)
class Sphere(_Geometry):
    """A solid static ball of ``radius`` (m) around ``center``; particles stay outside."""

    center: tuple
    radius: float
    kind: str = "sphere"

    @cached_property
    def kernel(self):
        """(kind, parameters) for the compiled contact loops (``contact_kernels``)."""
        return SPHERE, np.array([*self.center, self.radius], dtype=float)


@dataclass(frozen=True)
class Bowl(_Geometry):
    """The lower half of a spherical shell of ``radius`` (m), open on top; particles stay inside.

    Contact applies below the rim (y below the centre) and within ``thickness`` (m)
    outside the shell, or anywhere outside it for a particle that started the step
    inside, so a particle that passes over the rim is not dragged back in while a fast
    one cannot tunnel through the shell.
    """

    center: tuple
    radius: float
    thickness: float = 0.5
    kind: str = "bowl"

    @cached_property
    def kernel(self):
        """(kind, parameters) for the compiled contact loops (``contact_kernels``)."""
        return BOWL, np.array([*self.center, self.radius, self.thickness], dtype=float)


#: The reference scene's terrains (see shared/reference-scene.md).
TERRAINS = {
    "plane": lambda: Plane(point=(0.0, -1.0, 0.0), normal=(0.0, 1.0, 0.0)),
    "tilted-plane": lambda: Plane(point=(0.0, 0.0, 0.0), normal=(1.0, 1.0, 0.0)),
    "sphere": lambda: Sphere(center=(0.0, -1.0, 0.0), radius=3.0),
    "bowl": lambda: Bowl(center=(2.0, 7.0, 1.0), radius=7.0),
}


def terrain(name: str):
    """The reference collider called ``name`` (one of ``TERRAINS``)."""
    return TERRAINS[name]()
