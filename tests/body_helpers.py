"""Builders of scenes of several bodies for the body-contact tests (plain functions).

Until the multi-body scene format lands on main, a model of several cubes is made here by
concatenating single-cube models (``concatenate``), with the multi-body fields of the spec
(docs in core/model.py once it lands): ``body``, ``bodies``, ``surface_triangles``,
``triangle_body``, ``boundary_particles``, ``body_contact``.
"""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np

from softbody_app.core.model import ContactParameters, Model, build_model


@dataclasses.dataclass(frozen=True, eq=False)
class _MultiBodyModel(Model):
    body: np.ndarray = None
    bodies: tuple = ()
    surface_triangles: np.ndarray = None
    triangle_body: np.ndarray = None
    boundary_particles: np.ndarray = None
    body_contact: ContactParameters = None


def _frozen(values, dtype=float):
    array = np.ascontiguousarray(values, dtype=dtype)
    array.flags.writeable = False
    return array


def _boundary(n):
    a, b, c = np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij")
    edge = lambda i: (i == 0) | (i == n - 1)  # noqa: E731
    return np.flatnonzero((edge(a) | edge(b) | edge(c)).ravel())


def concatenate(scenes, body_contact=None) -> Model:
    """One model of the cubes of ``scenes`` (each a single-cube scene), colliders of the first."""
    models = [build_model(s) for s in scenes]
    offsets = np.cumsum([0] + [m.num_particles for m in models])
    cat = lambda name: np.concatenate([getattr(m, name) for m in models])  # noqa: E731
    quads = [m.surface_quads + o for m, o in zip(models, offsets)]
    triangles = [np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]) for q in quads]
    first = models[0]
    return _MultiBodyModel(
        n=0, size=first.size,
        rest_positions=_frozen(cat("rest_positions")),
        initial_velocities=_frozen(cat("initial_velocities")),
        mass=_frozen(cat("mass")),
        spring_ends=_frozen(np.concatenate([m.spring_ends + o for m, o in zip(models, offsets)]),
                            np.int64),
        rest_length=_frozen(cat("rest_length")),
        spring_stiffness=_frozen(cat("spring_stiffness")),
        spring_damping=_frozen(cat("spring_damping")),
        spring_type=_frozen(cat("spring_type"), np.int8),
        gravity=first.gravity, colliders=first.colliders, contact=first.contact,
        surface_quads=_frozen(np.concatenate(quads), np.int64),
        body=_frozen(np.repeat(np.arange(len(models)), [m.num_particles for m in models]),
                     np.int32),
        bodies=tuple(SimpleNamespace(start=int(offsets[i]), stop=int(offsets[i + 1]), n=m.n,
                                     size=m.size) for i, m in enumerate(models)),
        surface_triangles=_frozen(np.concatenate(triangles), np.int64),
        triangle_body=_frozen(np.repeat(np.arange(len(models)), [len(t) for t in triangles]),
                              np.int64),
        boundary_particles=_frozen(np.concatenate([_boundary(m.n) + o
                                                   for m, o in zip(models, offsets)]), np.int64),
        body_contact=body_contact or first.contact,
    )


def winding_numbers(points, vertices, triangles):
    """Generalised winding number (1 inside, 0 outside) of each point about a closed surface.

    The sum of the triangles' signed solid angles over 4 pi (Van Oosterom and Strackee 1983);
    independent of the contact code, for the tests' inside-ness checks.
    """
    a = vertices[triangles[:, 0]][None] - points[:, None]
    b = vertices[triangles[:, 1]][None] - points[:, None]
    c = vertices[triangles[:, 2]][None] - points[:, None]
    la, lb, lc = (np.linalg.norm(u, axis=2) for u in (a, b, c))
    numerator = np.einsum("pti,pti->pt", a, np.cross(b, c))
    denominator = (la * lb * lc + np.einsum("pti,pti->pt", a, b) * lc
                   + np.einsum("pti,pti->pt", b, c) * la + np.einsum("pti,pti->pt", c, a) * lb)
    return 2.0 * np.arctan2(numerator, denominator).sum(axis=1) / (4.0 * np.pi)


def distance_to_triangles(points, vertices, triangles):
    """Distance (m) of each point to the nearest of the triangles (closest points, exact)."""
    p = points[:, None]
    a = vertices[triangles[:, 0]][None]
    b = vertices[triangles[:, 1]][None]
    c = vertices[triangles[:, 2]][None]
    # minimise |a + s (b - a) + t (c - a) - p| over the triangle: the interior stationary
    # point if it lies inside, else the best of the three edges
    e0, e1, g = b - a, c - a, p - a
    d00 = (e0 * e0).sum(-1)
    d01 = (e0 * e1).sum(-1)
    d11 = (e1 * e1).sum(-1)
    d20 = (g * e0).sum(-1)
    d21 = (g * e1).sum(-1)
    den = d00 * d11 - d01 * d01
    s = (d11 * d20 - d01 * d21) / den
    t = (d00 * d21 - d01 * d20) / den
    inside = (s >= 0) & (t >= 0) & (s + t <= 1)
    best = np.where(inside, np.linalg.norm(g - s[..., None] * e0 - t[..., None] * e1, axis=-1),
                    np.inf)
    for u, w in ((a, b), (b, c), (c, a)):
        edge = w - u
        h = np.clip(((p - u) * edge).sum(-1) / (edge * edge).sum(-1), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - u - h[..., None] * edge, axis=-1))
    return best.min(axis=1)


def deepest_inside(model, x) -> float:
    """Deepest (m) any boundary particle of one body lies inside another body's closed surface."""
    deepest = 0.0
    points = model.boundary_particles
    for body in range(len(model.bodies)):
        triangles = model.surface_triangles[model.triangle_body == body]
        others = points[model.body[points] != body]
        inside = winding_numbers(x[others], x, triangles) > 0.5
        if inside.any():
            deepest = max(deepest, distance_to_triangles(x[others[inside]], x, triangles).max())
    return deepest
