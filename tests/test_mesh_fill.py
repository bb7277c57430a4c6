"""softbody_app.meshes: reading closed surfaces and filling them with lattice points.

The fill (ray parity along z with an exact tie rule) is checked against inside tests that
share nothing with it: the analytic ball, the half-spaces of a convex polyhedron, and the
generalised winding number (solid angles) of the shipped non-convex star.
"""
from pathlib import Path

import numpy as np
import pytest

pv = pytest.importorskip("pyvista")

from softbody_app.core.embedding import icosphere  # noqa: E402
from softbody_app.core.errors import SceneError  # noqa: E402
from softbody_app.meshes import fill_lattice, read_mesh  # noqa: E402
from softbody_app.meshes.surface import close_check, signed_volume  # noqa: E402

STAR = Path(__file__).resolve().parents[1] / "assets" / "meshes" / "gummy_star.ply"


def winding_number(points, vertices, faces):
    """Generalised winding number (Jacobson et al. 2013): 1 inside a closed outward surface,
    0 outside, from the solid angles of its triangles (Van Oosterom and Strackee)."""
    total = np.zeros(len(points))
    corners = [vertices[faces[:, k]].T[:, None, :] for k in range(3)]   # (3, 1, F) each
    for start in range(0, len(points), 200):
        p = points[start:start + 200].T[:, :, None]                      # (3, P, 1)
        (ax, ay, az), (bx, by, bz), (cx, cy, cz) = (c - p for c in corners)
        la, lb, lc = (np.sqrt(x * x + y * y + z * z) for x, y, z in
                      ((ax, ay, az), (bx, by, bz), (cx, cy, cz)))
        det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
        den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc
               + (ax * cx + ay * cy + az * cz) * lb + (bx * cx + by * cy + bz * cz) * la)
        # a point in a triangle's plane, outside it, sees no solid angle; atan2(+-0, den < 0)
        # would say +-2 pi there
        omega = np.where(np.abs(det) <= 1e-12 * la * lb * lc, 0.0, 2.0 * np.arctan2(det, den))
        total[start:start + 200] = omega.sum(axis=1) / (4 * np.pi)
    return total


def box_points(vertices, spacing):
    """Every point of the fill's lattice box (the same centred grid the fill uses)."""
    from softbody_app.meshes.fill import lattice_box
    origin, counts = lattice_box(vertices, spacing)
    grid = np.stack(np.meshgrid(*[np.arange(c) for c in counts], indexing="ij"), -1).reshape(-1, 3)
    return origin + grid * spacing


def filled_points(vertices, faces, spacing):
    lattice, origin = fill_lattice(vertices, faces, spacing)
    assert lattice.min() == 0
    return origin + lattice * spacing


def as_set(points, spacing):
    return set(map(tuple, np.round(points / spacing).astype(np.int64)))


# --- fills against independent inside tests ------------------------------------------------
@pytest.mark.parametrize("radius,spacing", [(1.0, 0.13), (2.3, 0.21), (0.95, 0.3)])
def test_ball_fill_equals_the_analytic_ball_and_the_polyhedron(radius, spacing):
    vertices, faces = icosphere(radius, 4)                   # 5120 triangles, vertices on the ball
    grid = box_points(vertices, spacing)
    r = np.linalg.norm(grid, axis=1)
    # the polyhedron is inside the ball and outside its inscribed radius; its exact inside
    # test: on the inner side of every face plane
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    offset = np.einsum("ij,ij->i", normal, a)
    inscribed = offset.min()
    polyhedron = (grid @ normal.T < offset).all(axis=1)
    inside = filled_points(vertices, faces, spacing)
    assert as_set(inside, spacing) == as_set(grid[polyhedron], spacing)
    # no lattice point lies between the inscribed radius and the ball: the analytic ball's count
    assert not ((r >= inscribed) & (r < radius)).any()
    assert len(inside) == int((r < radius).sum())
    assert len(inside) == pytest.approx(4 / 3 * np.pi * radius ** 3 / spacing ** 3, rel=0.15)


def test_star_fill_equals_the_winding_number():
    vertices, faces = read_mesh(STAR)
    for spacing in (0.1, 0.13):
        grid = box_points(vertices, spacing)
        w = winding_number(grid, vertices, faces)
        assert (np.abs(w - np.round(w)) < 1e-6).all()        # no lattice point on the surface
        expected = grid[np.round(w) == 1]
        inside = filled_points(vertices, faces, spacing)
        assert len(inside) == len(expected) > 300
        assert as_set(inside, spacing) == as_set(expected, spacing)


def test_fill_is_independent_of_the_surface_orientation_and_rotation():
    vertices, faces = read_mesh(STAR)
    rng = np.random.default_rng(7)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    turned = vertices @ q.T
    spacing = 0.11
    grid = box_points(turned, spacing)
    expected = grid[np.round(winding_number(grid, turned, faces)) == 1]
    for f in (faces, faces[:, ::-1]):                        # inward faces: same inside
        assert as_set(filled_points(turned, f, spacing), spacing) == as_set(expected, spacing)


def test_rays_exactly_through_vertices_and_edges_count_once():
    """Octahedron |x|+|y|+|z| < 1.1 and cube |x|,|y|,|z| < 1.05 at spacing 0.25: lattice
    columns run exactly through the octahedron's top and bottom vertices and along projected
    edges, and along the diagonals that split the cube's faces."""
    v = np.array([[1.1, 0, 0], [-1.1, 0, 0], [0, 1.1, 0], [0, -1.1, 0], [0, 0, 1.1], [0, 0, -1.1]])
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    v, f = close_check(v, f)
    grid = box_points(v, 0.25)
    assert (np.abs(grid[:, :2]) < 1e-12).all(axis=1).any()   # a column through the apex
    expected = grid[np.abs(grid).sum(axis=1) < 1.1]
    assert as_set(filled_points(v, f, 0.25), 0.25) == as_set(expected, 0.25)
    cube = pv.Cube(x_length=2.1, y_length=2.1, z_length=2.1).triangulate().clean()
    v, f = close_check(np.asarray(cube.points), cube.faces.reshape(-1, 4)[:, 1:])
    assert len(filled_points(v, f, 0.25)) == 9 ** 3


def test_columns_through_every_vertex_and_along_vertical_faces():
    """A ball whose vertices are snapped in x and y onto lattice columns: every vertex is on a
    column, many triangles stand vertical (edge-on to the rays) and fold.  Wherever the point
    is off the surface (integral winding number), the fill's parity must equal it."""
    from softbody_app.meshes.fill import lattice_box
    rng = np.random.default_rng(0)
    h = 0.25
    for _ in range(4):
        v, f = icosphere(2.0, 2)
        v = v @ np.linalg.qr(rng.normal(size=(3, 3)))[0].T
        v[:, :2] = np.round(v[:, :2] / (2 * h)) * (2 * h)
        v[:, 2] += rng.normal(size=len(v)) * 0.01
        origin, _ = lattice_box(v, h)
        assert np.allclose((v[:, :2] - origin[:2]) / h, np.round((v[:, :2] - origin[:2]) / h))
        grid = box_points(v, h)
        w = winding_number(grid, v, f)
        off_surface = np.abs(w - np.round(w)) < 1e-6
        assert off_surface.sum() > 0.9 * len(grid)
        expected = as_set(grid[off_surface & (np.round(w) == 1)], h)
        on_surface = as_set(grid[~off_surface], h)
        filled = as_set(filled_points(v, f, h), h)
        assert len(expected) > 1500
        assert (filled ^ expected) <= on_surface


# --- reading ---------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply", ".vtk", ".vtp"])
def test_every_format_reads_to_the_same_closed_outward_surface(tmp_path, suffix):
    sphere = pv.Sphere(radius=1.5, theta_resolution=24, phi_resolution=16)
    path = tmp_path / f"ball{suffix}"
    sphere.save(path)
    vertices, faces = read_mesh(path)
    assert faces.shape[1] == 3 and len(faces) == sphere.triangulate().n_cells
    assert signed_volume(vertices, faces) == pytest.approx(sphere.volume, rel=1e-5)
    assert signed_volume(vertices, faces) > 0


def test_an_inward_surface_is_flipped_outward(tmp_path):
    v, f = icosphere(1.0, 2)
    path = tmp_path / "inward.ply"
    pv.PolyData(v, faces=np.hstack([np.full((len(f), 1), 3), f[:, ::-1]]).ravel()).save(path)
    vertices, faces = read_mesh(path)
    assert signed_volume(vertices, faces) == pytest.approx(signed_volume(v, f), rel=1e-6)


def test_the_shipped_star_is_closed_and_small():
    vertices, faces = read_mesh(STAR)
    assert 1000 < len(faces) <= 4000
    assert signed_volume(vertices, faces) > 0.3


# --- errors: one line naming the file and what is wrong ----------------------------------
def error_of(path, spacing=None):
    with pytest.raises(SceneError) as info:
        vertices, faces = read_mesh(path)
        if spacing is not None:
            fill_lattice(vertices, faces, spacing, name=str(path))
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


def test_missing_file_and_unsupported_type(tmp_path):
    assert "no such file" in error_of(tmp_path / "nope.stl")
    bad = tmp_path / "shape.step"
    bad.write_text("x")
    message = error_of(bad)
    assert "unsupported type '.step'" in message and "stl, obj, ply, vtk, vtp" in message


def test_unreadable_file(tmp_path):
    path = tmp_path / "junk.ply"
    path.write_bytes(b"this is not a ply file\n\x00\x01")
    assert "cannot read it as PLY" in error_of(path)
    # the same with VTK's warnings off, as after render.quiet.quiet_vtk() in a render
    from vtkmodules.vtkCommonCore import vtkObject
    was_on = vtkObject.GetGlobalWarningDisplay()
    vtkObject.GlobalWarningDisplayOff()
    try:
        assert "cannot read it as PLY: no points found" in error_of(path)
    finally:
        vtkObject.SetGlobalWarningDisplay(was_on)


def test_no_triangles(tmp_path):
    path = tmp_path / "lines.vtp"
    pv.PolyData(np.eye(3), lines=np.array([2, 0, 1, 2, 1, 2])).save(path)
    assert "no triangles" in error_of(path)


def test_open_and_non_manifold_surfaces_say_how_many_edges(tmp_path):
    path = tmp_path / "open.stl"
    v, f = icosphere(1.0, 1)
    pv.PolyData(v, faces=np.hstack([np.full((len(f) - 1, 1), 3), f[1:]]).ravel()).save(path)
    assert "not closed: 3 boundary edges" in error_of(path)
    # a third triangle on one edge of a tetrahedron
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1.0]])
    f = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2], [0, 1, 4]])
    path = tmp_path / "fin.ply"
    pv.PolyData(tet, faces=np.hstack([np.full((5, 1), 3), f]).ravel()).save(path)
    message = error_of(path)
    assert "1 non-manifold edge" in message and "2 boundary edges" in message


def test_inconsistent_orientation(tmp_path):
    v, f = icosphere(1.0, 1)
    f = f.copy()
    f[0] = f[0, ::-1]
    path = tmp_path / "flipped.obj"
    pv.PolyData(v, faces=np.hstack([np.full((len(f), 1), 3), f]).ravel()).save(path)
    assert "not consistently oriented (3 edges" in error_of(path)


def test_empty_at_that_spacing_suggests_a_spacing(tmp_path):
    # a thin ring: the centred lattice at 0.8 m straddles its 0.2 m thick tube
    path = tmp_path / "ring.stl"
    pv.ParametricTorus(ringradius=1.0, crosssectionradius=0.1).save(path)
    message = error_of(path, spacing=0.8)
    assert "no lattice point inside at spacing 0.8 m" in message
    assert "0.2 m across at its thinnest" in message and "use spacing < 0.1 m" in message
    # and the spacing it suggests works
    vertices, faces = read_mesh(path)
    assert len(fill_lattice(vertices, faces, 0.099)[0]) > 0


def test_too_fine_a_spacing_is_refused_before_allocating(tmp_path):
    vertices, faces = read_mesh(STAR)
    with pytest.raises(SceneError, match="lattice box, over"):
        fill_lattice(vertices, faces, 1e-3, name="star")
