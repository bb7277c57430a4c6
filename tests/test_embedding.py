"""core.embedding: trilinear embedding of a drawn surface in a body's lattice.

Trilinear interpolation (and extrapolation) reproduces every affine function exactly, so the
embedded rest vertices are the vertices, and a rigid motion or a uniform stretch of the lattice
moves them exactly; a wrong cell, corner order or weight breaks both.
"""
import numpy as np
import pytest

from softbody_app.core.embedding import CORNERS, embed, embedded_points, icosphere


def ball_lattice(radius, spacing):
    """Lattice points (integer coords) of the centred grid inside |p| < radius, and the origin."""
    n = int(np.floor(radius / spacing))
    g = np.arange(-n, n + 1)
    c = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    c = c[np.linalg.norm(c * spacing, axis=1) < radius]
    return c - c.min(axis=0), c.min(axis=0) * spacing


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.mark.parametrize("spacing", [0.3, 0.17])
def test_embedding_reproduces_rest_vertices_and_rigid_motion(spacing):
    rng = np.random.default_rng(4)
    vertices, faces = icosphere(1.0, 3)
    lattice, origin = ball_lattice(1.0, spacing)
    cells, weights = embed(vertices, lattice, spacing, origin)
    assert cells.shape == weights.shape == (len(vertices), 8)
    assert cells.min() >= 0 and cells.max() < len(lattice)
    assert np.allclose(weights.sum(axis=1), 1.0, atol=1e-13)
    # every cell is a real lattice cell: corner k of vertex i is the base + CORNERS[k]
    corners = lattice[cells]
    assert (corners - corners[:, :1] == CORNERS[None]).all()
    rest = origin + lattice * spacing
    assert np.abs(embedded_points(rest, cells, weights) - vertices).max() < 1e-12
    # the surface lies outside the inner lattice: some vertices must extrapolate
    assert (weights < 0).any()
    rotation = random_rotation(rng)
    shift = rng.normal(size=3) * 5.0
    moved = embedded_points(rest @ rotation.T + shift, cells, weights)
    assert np.abs(moved - (vertices @ rotation.T + shift)).max() < 1e-11
    stretch = np.diag([1.3, 0.7, 1.1])
    assert np.abs(embedded_points(rest @ stretch.T, cells, weights) - vertices @ stretch.T).max() < 1e-12


def test_vertex_inside_a_complete_cell_uses_that_cell_with_weights_in_0_1():
    lattice = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3)
    spacing = np.array([0.5, 0.25, 1.0])
    points = np.array([[0.3, 0.1, 0.2], [0.9, 0.4, 1.5], [0.5, 0.25, 1.0]])  # last: a lattice point
    cells, weights = embed(points, lattice, spacing)
    assert (weights >= -1e-15).all() and (weights <= 1 + 1e-15).all()
    base = lattice[cells[:, 0]]
    assert (base == np.floor(points / spacing).clip(0, 1)).all()
    # the lattice point itself: weight 1 on that particle
    on = np.argmax(weights[2])
    assert weights[2, on] == pytest.approx(1.0) and (lattice[cells[2, on]] == [1, 1, 1]).all()
    # trilinear weights of (0.6, 0.4, 0.2) in cell 0: product of 1-D weights, corner order
    w = weights[0]
    t = points[0] / spacing
    expected = [np.prod([t[d] if CORNERS[k, d] else 1 - t[d] for d in range(3)]) for k in range(8)]
    assert np.allclose(w, expected)


def test_vertex_beside_a_missing_corner_uses_the_nearest_complete_cell():
    # a 3x3x3 block missing corner (2, 2, 2): the cell at base (1, 1, 1) is incomplete
    lattice = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3)
    lattice = lattice[~(lattice == 2).all(axis=1)]
    point = np.array([[1.6, 1.5, 1.55]])
    cells, weights = embed(point, lattice, 1.0)
    base = lattice[cells[0, 0]]
    assert tuple(base) != (1, 1, 1)
    assert embedded_points(lattice.astype(float), cells, weights) == pytest.approx(point)
    assert weights.min() < 0                    # extrapolated out of its cell


def test_a_body_without_complete_cells_ties_vertices_to_the_nearest_particle():
    lattice = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]])       # no cube of 8
    points = np.array([[0.9, 0.1, 0.0], [0.1, 0.7, 0.3]])
    cells, weights = embed(points, lattice, 1.0)
    assert (weights[:, 0] == 1.0).all() and (weights[:, 1:] == 0).all()
    assert list(cells[:, 0]) == [1, 2]


def test_icosphere_is_closed_outward_and_on_the_sphere():
    v, f = icosphere(2.0, 2)
    assert len(f) == 20 * 16 and len(v) == 10 * 16 + 2       # Euler: V = F / 2 + 2
    assert np.allclose(np.linalg.norm(v, axis=1), 2.0)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c)
    assert (outward > 0).all()
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    assert (np.unique(edges, axis=0, return_counts=True)[1] == 2).all()


def test_nearest_complete_cell_search_equals_brute_force():
    """The growing-block search must find the cell nearest by distance to its cube, as a
    comparison with every complete cell does, for points near and far from the lattice."""
    from softbody_app.core import embedding
    rng = np.random.default_rng(11)
    lattice, _ = ball_lattice(3.0, 0.5)
    lattice = lattice[rng.random(len(lattice)) > 0.15]          # holes: many incomplete cells
    points = lattice.min(axis=0) + rng.random((400, 3)) * (np.ptp(lattice, axis=0) + 12) - 6
    cells, weights = embed(points, lattice, 1.0)
    assert np.abs(embedded_points(lattice.astype(float), cells, weights) - points).max() < 1e-10
    chosen = lattice[cells[:, 0]]
    present = set(map(tuple, lattice))
    complete = np.array([c for c in {tuple(p) for p in lattice}
                         if all((c[0] + a, c[1] + b, c[2] + d) in present for a, b, d in CORNERS)])

    def box_distance(p, base):
        gap = np.maximum(np.maximum(base - p, p - (base + 1.0)), 0.0)
        return np.sqrt((gap ** 2).sum(axis=-1))

    best = box_distance(points[:, None, :], complete[None].astype(float)).min(axis=1)
    assert np.allclose(box_distance(points, chosen.astype(float)), best, atol=1e-12)
