"""Static colliders: the terrains the cube lands on.

Each collider gives a signed distance ``phi`` (m, positive in free space), the unit
normal pointing into free space and the closest surface point, all vectorized over
particles.  Where a collider does not apply (above the bowl's rim), ``phi`` is +inf.
``signed_distance(x, x0)`` may be given the positions at the start of the step, so
that a thin collider (the bowl's shell) still catches a particle that crossed it
within one step, however far it went.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .contact_kernels import BOWL, PLANE, SPHERE

_UP = np.array([0.0, 1.0, 0.0])


def _unit(vector) -> np.ndarray:
    vector = np.asarray(vector, dtype=float)
    return vector / np.linalg.norm(vector)


@dataclass(frozen=True)
class Plane:
    """Half-space ``(x - point) . normal >= 0``; ``size`` (m) is only how large it is drawn."""

    point: tuple
    normal: tuple
    size: float = 60.0
    kind: str = "plane"

    def __post_init__(self):
        object.__setattr__(self, "normal", tuple(_unit(self.normal)))

    def signed_distance(self, x: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        return (x - np.asarray(self.point)) @ np.asarray(self.normal)

    def normals(self, x: np.ndarray) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.normal), x.shape)

    def closest_point(self, x: np.ndarray) -> np.ndarray:
        return x - self.signed_distance(x)[:, None] * np.asarray(self.normal)

    @cached_property
    def kernel(self):
        """(kind, parameters) for the compiled contact loops (``contact_kernels``)."""
        return PLANE, np.array([*self.point, *self.normal], dtype=float)


@dataclass(frozen=True)
class Sphere:
    """A solid static ball of ``radius`` (m) around ``center``; particles stay outside."""

    center: tuple
    radius: float
    kind: str = "sphere"

    def _offset(self, x):
        d = x - np.asarray(self.center)
        r = np.linalg.norm(d, axis=1)
        return d, r

    def signed_distance(self, x: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        return self._offset(x)[1] - self.radius

    def normals(self, x: np.ndarray) -> np.ndarray:
        d, r = self._offset(x)
        # a particle exactly at the centre is pushed up rather than given a NaN normal
        return np.where(r[:, None] > 0.0, d / np.maximum(r, 1e-300)[:, None], _UP)

    def closest_point(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.center) + self.radius * self.normals(x)

    @cached_property
    def kernel(self):
        """(kind, parameters) for the compiled contact loops (``contact_kernels``)."""
        return SPHERE, np.array([*self.center, self.radius], dtype=float)


@dataclass(frozen=True)
class Bowl:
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

    def _offset(self, x):
        d = np.asarray(self.center) - x
        r = np.linalg.norm(d, axis=1)
        return d, r

    def signed_distance(self, x: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        d, r = self._offset(x)
        phi = self.radius - r
        reach = r <= self.radius + self.thickness
        if x0 is not None:
            started_inside = ((np.linalg.norm(np.asarray(self.center) - x0, axis=1) <= self.radius)
                              & (x0[:, 1] <= self.center[1]))
            reach |= started_inside
        return np.where((x[:, 1] > self.center[1]) | ~reach, np.inf, phi)

    def normals(self, x: np.ndarray) -> np.ndarray:
        d, r = self._offset(x)
        return np.where(r[:, None] > 0.0, d / np.maximum(r, 1e-300)[:, None], _UP)

    def closest_point(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.center) - self.radius * self.normals(x)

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
