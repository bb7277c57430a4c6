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
