"""Collider geometry written once: signed distance, unit normal and closest point of each kind.

A collider is a ``kind`` (``PLANE``, ``SPHERE``, ``BOWL``) and a flat parameter array
(``colliders.*.kernel``): a plane's point and unit normal, a sphere's centre and radius, a
bowl's centre, radius and shell thickness.  ``geometry`` is the per-particle function the
compiled contact loops inline (``contact_kernels``, with ``kind`` a compile-time constant);
``signed_distances``, ``normals`` and ``closest_points`` are the same function over arrays,
for numpy code (``colliders``, the implicit solver's active set).

The signed distance is positive in free space; the normal is the unit vector into free
space; the closest point is ``x - phi n``.  A bowl applies below its rim, within its
thickness outside the shell, or anywhere outside it for a particle that started the step
inside (no tunnelling); elsewhere its distance is +inf.  A particle exactly at a centre gets
the normal +y rather than a NaN.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

PLANE, SPHERE, BOWL = 0, 1, 2


@njit(inline="always")
def surface(kind, p, x, i):
    """Particle i's signed distance (m) to the whole surface (a bowl's full sphere, no reach
    test) and the unit normal into free space."""
    if kind == PLANE:
        phi = (x[i, 0] - p[0]) * p[3] + (x[i, 1] - p[1]) * p[4] + (x[i, 2] - p[2]) * p[5]
        return phi, p[3], p[4], p[5]
    dx = x[i, 0] - p[0]
    dy = x[i, 1] - p[1]
    dz = x[i, 2] - p[2]
    r = math.sqrt(dx * dx + dy * dy + dz * dz)
    if kind == SPHERE:
        if r > 0.0:
            return r - p[3], dx / r, dy / r, dz / r
        return r - p[3], 0.0, 1.0, 0.0
    if r > 0.0:
        return p[3] - r, -dx / r, -dy / r, -dz / r
    return p[3] - r, 0.0, 1.0, 0.0


@njit(inline="always")
def _bowl_reaches(p, x, x0, i, started):
    """Whether the bowl applies to particle i: below its rim, and within its thickness outside
    the shell or (``started``) having started the step inside it at ``x0``."""
    if x[i, 1] > p[1]:
        return False
    dx = x[i, 0] - p[0]
    dy = x[i, 1] - p[1]
    dz = x[i, 2] - p[2]
    if math.sqrt(dx * dx + dy * dy + dz * dz) <= p[3] + p[4]:
        return True
    if not started:
        return False
    ex = x0[i, 0] - p[0]
    ey = x0[i, 1] - p[1]
    ez = x0[i, 2] - p[2]
    return math.sqrt(ex * ex + ey * ey + ez * ez) <= p[3] and x0[i, 1] <= p[1]


@njit(inline="always")
def geometry(kind, p, x, x0, i, started=True):
    """Particle i's signed distance (m, +inf where the collider does not apply) and unit normal
    into free space; ``x0`` the step's start (read only for a bowl when ``started``)."""
    phi, n0, n1, n2 = surface(kind, p, x, i)
    if kind == BOWL and not _bowl_reaches(p, x, x0, i, started):
        phi = math.inf
    return phi, n0, n1, n2


@njit(cache=True, nogil=True)
def _distances(kind, p, x, x0, started, out):
    for i in range(x.shape[0]):
        out[i] = geometry(kind, p, x, x0, i, started)[0]


@njit(cache=True, nogil=True)
def _normals_and_closest(kind, p, x, normal, closest):
    for i in range(x.shape[0]):
        phi, n0, n1, n2 = surface(kind, p, x, i)
        normal[i, 0], normal[i, 1], normal[i, 2] = n0, n1, n2
        closest[i, 0] = x[i, 0] - phi * n0
        closest[i, 1] = x[i, 1] - phi * n1
        closest[i, 2] = x[i, 2] - phi * n2


def _points(x) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=float).reshape(-1, 3)


def signed_distances(kind, p, x, x0=None) -> np.ndarray:
    """(N,) signed distances (m) of points ``x`` (N, 3); ``x0`` the step's start, if known."""
    x = _points(x)
    out = np.empty(x.shape[0])
    started = x0 is not None
    _distances(kind, p, x, _points(x0) if started else x, started, out)
    return out


def normals(kind, p, x) -> np.ndarray:
    """(N, 3) unit normals into free space at points ``x`` (N, 3)."""
    return normals_and_closest_points(kind, p, x)[0]


def closest_points(kind, p, x) -> np.ndarray:
    """(N, 3) closest surface points (m) to points ``x`` (N, 3): ``x - phi n``."""
    return normals_and_closest_points(kind, p, x)[1]


def normals_and_closest_points(kind, p, x):
    x = _points(x)
    normal = np.empty_like(x)
    closest = np.empty_like(x)
    _normals_and_closest(kind, p, x, normal, closest)
    return normal, closest
