"""render.body_surface: the drawn surface of one body from particle arrays.

An embedded surface whose vertices sit on lattice particles must be drawn exactly on them, and
fields carried through the embedding must equal the trilinear interpolation of the particle
values; the quad path must equal the old single-cube drawing (BodyFields).
"""
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("pyvista")

from softbody_app.core import build_model, load_preset  # noqa: E402
from softbody_app.core import lattice as cube_lattice  # noqa: E402
from softbody_app.core.embedding import embed, icosphere  # noqa: E402
from softbody_app.render.body_fields import BodyFields  # noqa: E402
from softbody_app.render.body_surface import PALETTE, BodySurface, body_color, model_bodies  # noqa: E402


def cube_body(n=4):
    return SimpleNamespace(name="cube", shape="cube", embedding=None, color=None,
                           surface_quads=cube_lattice.surface_quads(n))


def test_quad_surface_matches_the_single_cube_drawing():
    model = build_model(load_preset("plane").with_values({"body.n": 5}))
    fields = BodyFields(model)
    body = BodySurface(model_bodies(model)[0])
    rng = np.random.default_rng(1)
    x = np.asarray(model.rest_positions) + 0.05 * rng.normal(size=(model.num_particles, 3))
    assert np.array_equal(body.particle_ids, fields.surface_ids)
    assert np.array_equal(body.points(x), fields.surface_points(x))
    assert np.array_equal(body.vertex_normals(body.points(x)), fields.vertex_normals(fields.surface_points(x)))
    values = rng.normal(size=model.num_particles)
    assert np.array_equal(body.values(values), values[fields.surface_ids])


def test_embedded_surface_moves_and_colours_trilinearly():
    n, h = 5, 0.5
    grid = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    rest = grid * h
    vertices, faces = icosphere(0.9, 2)
    vertices = vertices + 1.0                                   # inside the 2 m lattice box
    cells, weights = embed(vertices, grid, h)
    body = BodySurface(SimpleNamespace(name="ball", shape="sphere", color=None, surface_quads=None,
                                       embedding=SimpleNamespace(vertices=vertices, faces=faces,
                                                                 cells=cells, weights=weights)))
    assert body.embedded and body.num_vertices == len(vertices)
    assert body.faces[::4].tolist() == [3] * len(faces)
    assert np.allclose(body.points(rest), vertices, atol=1e-12)
    # an affine motion of the lattice moves the drawn surface exactly with it
    a = np.array([[1.1, 0.2, 0.0], [0.0, 0.9, 0.1], [0.05, 0.0, 1.0]])
    assert np.allclose(body.points(rest @ a.T + [3, -1, 2]), vertices @ a.T + [3, -1, 2], atol=1e-12)
    # a linear field is carried exactly: values at the vertices are its values there
    field = rest @ np.array([0.3, -0.2, 0.7]) + 1.5
    assert np.allclose(body.values(field), vertices @ np.array([0.3, -0.2, 0.7]) + 1.5, atol=1e-12)
    # normals of the drawn ball point outward from its centre
    normals = body.vertex_normals(body.points(rest))
    radial = (vertices - 1.0) / 0.9
    assert np.einsum("ij,ij->i", normals, radial).min() > 0.95


def test_colours_come_from_the_body_or_the_palette():
    assert body_color(cube_body(), 0) == PALETTE[0] == "#e0474c"   # the old single-cube red
    assert body_color(cube_body(), 1) == PALETTE[1]
    assert body_color(SimpleNamespace(color="#123456"), 3) == "#123456"
    assert body_color(SimpleNamespace(color=(0.1, 0.2, 0.3)), 3) == (0.1, 0.2, 0.3)
    assert len(set(PALETTE)) == len(PALETTE)
