"""Bodies of other shapes: lattice fill, spring and surface counts by formula, material that
does not depend on the lattice, the [[bodies]] format, and one-cube scenes as before."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh

from softbody_app.core import SceneError, load_preset, scene_from_dict, scene_to_toml
from softbody_app.core import bodies, lattice
from softbody_app.core.model import build_model
from softbody_app.core.scene import load_scene


def _box_scene(dims, size, **extra):
    return scene_from_dict({"bodies": [{"shape": "box", "dims": list(dims), "size": list(size), **extra}],
                            "colliders": []})


def _pairs_by_formula(dims, offsets):
    return sum(int(np.prod([max(d - abs(o), 0) for d, o in zip(dims, off)])) for off in offsets)


@pytest.mark.parametrize("dims", [(2, 2, 2), (3, 4, 5), (7, 2, 3)])
def test_box_counts_match_the_formulas(dims):
    model = build_model(_box_scene(dims, (3.0, 2.0, 1.5)))
    nx, ny, nz = dims
    assert model.num_particles == nx * ny * nz
    for name, offsets in lattice.SPRING_OFFSETS.items():
        assert len(model.springs_of_type(name)) == _pairs_by_formula(dims, offsets), name
    # the surface: one quad per outer cell face, 2 (ab + bc + ca) for a x b x c cells
    a, b, c = nx - 1, ny - 1, nz - 1
    assert len(model.surface_quads) == 2 * (a * b + b * c + c * a)
    inner = max(nx - 2, 0) * max(ny - 2, 0) * max(nz - 2, 0)
    assert len(model.boundary_particles) == nx * ny * nz - inner


def _enclosed_volume(x, triangles):
    """Divergence theorem: positive and equal to the volume for a closed, outward surface."""
    a, b, c = x[triangles[:, 0]], x[triangles[:, 1]], x[triangles[:, 2]]
    return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


def _edges_each_shared_twice(triangles):
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool(np.all(counts == 2))


def test_box_surface_is_closed_outward_and_encloses_the_box():
    model = build_model(_box_scene((4, 3, 5), (3.0, 2.0, 4.0), rotation=35.0))
    tri = model.surface_triangles
    assert _edges_each_shared_twice(tri)
    assert _enclosed_volume(model.rest_positions, tri) == pytest.approx(3.0 * 2.0 * 4.0, rel=1e-12)


@pytest.mark.parametrize("radius, spacing", [(1.0, 0.25), (2.0, 0.3), (1.5, 0.5)])
def test_sphere_fill_is_every_lattice_point_inside(radius, spacing):
    scene = scene_from_dict({"bodies": [{"shape": "sphere", "radius": radius, "spacing": spacing,
                                         "center": [0.0, 0.0, 0.0], "rotation": 0.0}], "colliders": []})
    model = build_model(scene)
    # independent count: every point of a cube of lattice around the centre, tested one by one
    # (the points in no complete cell, tips with no volume, are left out)
    k = int(radius / spacing) + 2
    inside = {(i, j, m) for i in range(-k, k + 1) for j in range(-k, k + 1) for m in range(-k, k + 1)
              if (i * i + j * j + m * m) * spacing ** 2 <= radius ** 2 * (1 + 1e-9)}
    corners = [(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    cells = {p for p in inside if all((p[0] + a, p[1] + b, p[2] + c) in inside for a, b, c in corners)}
    held = {(p[0] + a, p[1] + b, p[2] + c) for p in cells for a, b, c in corners}
    assert model.num_particles == len(held) <= len(inside)
    r = np.linalg.norm(model.rest_positions, axis=1)
    assert r.max() <= radius * (1 + 1e-9)
    # springs only between existing points: every structural spring is one spacing long
    assert np.allclose(np.linalg.norm(np.diff(model.rest_positions[model.springs_of_type("structural")], axis=1)[:, 0], axis=1), spacing)
    tri = model.surface_triangles
    assert _edges_each_shared_twice(tri)
    assert 0.0 < _enclosed_volume(model.rest_positions, tri) < 4.0 / 3.0 * np.pi * radius ** 3


def _cube_material(n):
    return scene_from_dict({"bodies": [{"shape": "cube", "n": n, "size": 4.0, "density": 15.625,
                                        "youngs_modulus": 32906.25, "damping_ratio": 0.3}],
                            "colliders": [], "world": {"gravity": [0.0, 0.0, 0.0]}})


def _stiffness_matrix(model):
    """The springs' stiffness matrix at rest (3N x 3N, dof 3 i + axis)."""
    x = model.rest_positions
    ends = model.spring_ends
    d = x[ends[:, 1]] - x[ends[:, 0]]
    nhat = d / np.linalg.norm(d, axis=1)[:, None]
    blocks = model.spring_stiffness[:, None, None] * nhat[:, :, None] * nhat[:, None, :]
    n = model.num_particles
    rows, cols, vals = [], [], []
    for a, b, sign in ((0, 0, 1), (1, 1, 1), (0, 1, -1), (1, 0, -1)):
        i, j = ends[:, a], ends[:, b]
        r = (3 * i[:, None, None] + np.arange(3)[None, :, None]).repeat(3, 2)
        c = (3 * j[:, None, None] + np.arange(3)[None, None, :]).repeat(3, 1)
        rows.append(r.ravel()), cols.append(c.ravel()), vals.append(sign * blocks.ravel())
    return sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * n, 3 * n))


def _slowest_frequency(model):
    """rad/s: the smallest non-rigid eigenfrequency of K v = omega^2 M v at rest (exact)."""
    K = _stiffness_matrix(model)
    M = sp.diags(np.repeat(model.mass, 3)).tocsc()
    lam = np.sort(eigsh(K, k=8, M=M, sigma=-1.0, which="LM", return_eigenvectors=False))
    return float(np.sqrt(lam[6]))  # six rigid modes first


def _slowest_frequency_ritz(model, coarse=7):
    """rad/s: the same by Rayleigh-Ritz on trilinear fields of a coarse^3 grid over the cube
    (an upper bound, close for the smooth slowest mode; exact solves at n = 30 take minutes)."""
    n = model.n
    t = np.linspace(0.0, coarse - 1.0, n)
    hat = np.maximum(0.0, 1.0 - np.abs(t[:, None] - np.arange(coarse)[None, :]))  # (n, coarse)
    P = sp.kron(sp.kron(sp.kron(hat, hat), hat), sp.eye(3)).tocsc()
    K = (P.T @ _stiffness_matrix(model) @ P).toarray()
    M = (P.T @ sp.diags(np.repeat(model.mass, 3)) @ P).toarray()
    from scipy.linalg import eigh
    lam = eigh(K, M, eigvals_only=True, subset_by_index=[0, 7])
    return float(np.sqrt(lam[6]))


def test_material_body_is_the_same_jelly_at_every_lattice():
    coarse, fine = build_model(_cube_material(10)), build_model(_cube_material(30))
    assert coarse.mass.sum() == pytest.approx(1000.0, rel=1e-12)
    assert fine.mass.sum() == pytest.approx(1000.0, rel=1e-12)
    w10 = _slowest_frequency(coarse)
    assert _slowest_frequency_ritz(coarse) == pytest.approx(w10, rel=0.02)  # the Ritz estimate is close
    w30 = _slowest_frequency_ritz(fine)
    assert abs(w30 / w10 - 1.0) < 0.05, (w10, w30)
    # per-particle coefficients (the seed's way) make n = 30 a different, far heavier body
    seed30 = build_model(load_preset("free").with_values({"body.n": 30}))
    assert seed30.mass.sum() == pytest.approx(27000.0)
    assert abs(_slowest_frequency_ritz(seed30) / w10 - 1.0) > 0.3


def test_material_is_assembled_over_the_cells():
    """Inside, the reference material is the seed's jelly (K = 2000 N/m, 1 kg); a particle or
    spring on the surface carries its share of the cells (half on a face, a quarter on an
    edge, an eighth at a corner), so that masses sum to density x volume exactly."""
    model = build_model(scene_from_dict({"bodies": [{"shape": "cube", "density": bodies.REFERENCE_DENSITY}]}))
    n = 10
    share = np.array([1.0, 0.5, 0.25, 0.125])
    boundary_axes = np.sum((model.bodies[0].lattice == 0) | (model.bodies[0].lattice == n - 1), axis=1)
    expected = bodies.REFERENCE_DENSITY * (4.0 / 9.0) ** 3 * share[boundary_axes]
    assert np.allclose(model.mass, expected)
    assert model.mass.sum() == pytest.approx(bodies.REFERENCE_DENSITY * 64.0, rel=1e-12)
    k = model.spring_stiffness
    assert k.max() == pytest.approx(2000.0) and np.allclose(model.spring_damping, 0.03 * k)
    edges = model.springs_of_type("structural")
    coords = model.bodies[0].lattice
    on_cube_edge = np.all(np.sum((coords[edges] == 0) | (coords[edges] == n - 1), axis=2) >= 2, axis=1)
    assert np.allclose(k[model.spring_type == 0][on_cube_edge], 500.0)


def test_one_cube_scenes_build_the_same_model_as_before():
    scene = load_preset("plane")
    model = build_model(scene)
    n = scene.body.n
    assert model.num_bodies == 1 and model.n == n and model.size == scene.body.size
    assert np.array_equal(model.surface_quads, lattice.surface_quads(n))
    x = lattice.cube_positions(n, scene.body.size, scene.body.center,
                               lattice.rotation_matrix(scene.body.rotation_axis, scene.body.rotation))
    assert np.array_equal(model.rest_positions, x)
    # the same scene written as [[bodies]] builds the same arrays
    again = scene_from_dict({"bodies": [{"n": n, "size": 4.0, "mass": 1.0, "center": list(scene.body.center),
                                         "rotation": scene.body.rotation,
                                         "rotation_axis": list(scene.body.rotation_axis)}],
                             "colliders": ["plane"]})
    other = build_model(again)
    for name in ("rest_positions", "mass", "spring_ends", "rest_length", "spring_stiffness", "spring_damping"):
        assert np.array_equal(getattr(model, name), getattr(other, name)), name


def test_several_bodies_are_contiguous_and_unconnected(tmp_path):
    scene = scene_from_dict({"bodies": [
        {"n": 3, "size": 1.0, "center": [0.0, 1.0, 0.0]},
        {"shape": "box", "dims": [2, 3, 4], "size": [1.0, 2.0, 3.0], "center": [5.0, 1.0, 0.0]},
        {"shape": "sphere", "radius": 1.0, "spacing": 0.5, "center": [-5.0, 2.0, 0.0], "name": "ball"}],
        "colliders": []})
    model = build_model(scene)
    assert [b.name for b in model.bodies] == ["body 1", "body 2", "ball"]
    assert [b.num_particles for b in model.bodies] == [27, 24, 27]  # the ball: 3^3 (no cell holds its 6 tips)
    assert np.array_equal(model.body, np.repeat(np.arange(3), [27, 24, model.bodies[2].num_particles]))
    # no spring joins two bodies
    assert np.array_equal(model.body[model.spring_ends[:, 0]], model.body[model.spring_ends[:, 1]])
    assert np.array_equal(model.triangle_body, model.body[model.surface_triangles[:, 0]])
    # the TOML round trip keeps every body
    path = tmp_path / "three.toml"
    path.write_text(scene_to_toml(scene))
    assert load_scene(path) == scene


@pytest.mark.parametrize("body, key, words", [
    ({"shape": "box", "size": [1.0, 1.0, 1.0]}, "bodies[0].dims", ["dims = [nx, ny, nz]"]),
    ({"shape": "box", "dims": [2, 2], "size": [1.0, 1.0, 1.0]}, "bodies[0].dims", ["3 integers >= 2"]),
    ({"shape": "box", "dims": [2, 2, 2], "size": 1.0}, "bodies[0].size", ["[Lx, Ly, Lz]"]),
    ({"shape": "cube", "size": [1.0, 2.0, 3.0]}, "bodies[0].size", ["box"]),
    ({"shape": "sphere"}, "bodies[0].radius", ["needs a radius"]),
    ({"shape": "sphere", "radius": 1.0, "n": 4}, "bodies[0].n", ["not a key of a sphere body"]),
    ({"shape": "mesh", "spacing": 0.2}, "bodies[0].file", ["needs file"]),
    ({"shape": "mesh", "file": "x.ply"}, "bodies[0].spacing", ["spacing"]),
    ({"shape": "blob"}, "bodies[0].shape", ["one of cube, box, sphere, mesh"]),
    ({"density": 1000.0, "mass": 2.0}, "bodies[0].mass", ["either mass and springs or density"]),
    ({"youngs_modulus": -1.0}, "bodies[0].youngs_modulus", ["a number > 0", "Pa"]),
    ({"damping_ratio": -0.1}, "bodies[0].damping_ratio", ["a number >= 0"]),
    ({"density": 0.0}, "bodies[0].density", ["a number > 0"]),
    ({"shape": "sphere", "radius": 1.0, "spacing": 0.0}, "bodies[0].spacing", ["a number > 0"]),
    ({"name": 3}, "bodies[0].name", ["a string"]),
    ({"color": 3}, "bodies[0].color", ["a string"]),
])
def test_bad_body_keys_are_one_line_errors(body, key, words):
    with pytest.raises(SceneError) as err:
        scene_from_dict({"bodies": [body]})
    message = str(err.value)
    assert "\n" not in message and message.startswith(key + ":"), message
    for word in words:
        assert word in message, (word, message)


def test_both_scene_formats_at_once_and_duplicate_names_are_errors():
    with pytest.raises(SceneError, match=r"^body: give either one \[body\]"):
        scene_from_dict({"body": {"n": 3}, "bodies": [{"n": 3}]})
    with pytest.raises(SceneError, match=r"^bodies\[1\]\.name: 'a' is already"):
        scene_from_dict({"bodies": [{"name": "a"}, {"name": "a"}]})


def test_body_keys_of_one_body_change_only_that_body():
    scene = scene_from_dict({"bodies": [{"n": 3, "size": 1.0}, {"n": 4, "size": 1.0, "center": [3.0, 9.0, 0.0]}]})
    changed = scene.with_values({"bodies.1.springs.shear.stiffness": 500.0, "bodies.1.n": 5})
    assert changed.bodies[0] == scene.bodies[0]
    assert changed.bodies[1].n == 5 and changed.bodies[1].springs.shear.stiffness == 500.0
    with pytest.raises(SceneError, match=r"^bodies\.7\.n: there is no body 7"):
        scene.with_values({"bodies.7.n": 3})


def test_per_body_energies_add_up():
    from softbody_app.core.simulation import Simulation

    scene = scene_from_dict({"bodies": [{"n": 3, "size": 1.0, "velocity": [1.0, 0.0, 0.0]},
                                        {"n": 4, "size": 1.0, "center": [3.0, 9.0, 0.0], "mass": 2.0}],
                             "colliders": []})
    sim = Simulation.from_scene(scene)
    sim.step(20)
    e = sim.energies()
    assert len(e["bodies"]) == 2
    for key in ("kinetic", "spring", "gravity", "total"):
        assert sum(b[key] for b in e["bodies"]) == pytest.approx(e[key], rel=1e-12, abs=1e-12)
    assert e["bodies"][0]["kinetic"] > 0.5 * 27 * 1.0 * 1.0 ** 2 * 0.99


def test_bodies_that_start_inside_one_another_are_refused(tmp_path):
    from softbody_app.cli.main import main
    from softbody_app.core.preflight import check_scene

    scene = scene_from_dict({"bodies": [{"n": 4, "size": 2.0, "center": [0.0, 1.2, 0.0]},
                                        {"shape": "sphere", "radius": 1.0, "spacing": 0.3,
                                         "center": [0.0, 2.5, 0.0]}], "colliders": ["plane"]})
    with pytest.raises(SceneError, match=r"^bodies\[1\]\.center: bodies\[0\] starts inside bodies\[1\]"):
        check_scene(scene)
    apart = scene.with_values({"bodies.1.center": [0.0, 3.3, 0.0]})  # 0.1 m above the cube's top
    assert check_scene(apart).particles == 64 + build_model(apart).bodies[1].num_particles
    path = tmp_path / "overlap.toml"
    path.write_text(scene_to_toml(scene))
    assert main(["simulate", "--scene", str(path), "--duration", "0.01", "--no-progress"]) == 2


def test_a_bad_lattice_is_named_by_its_body():
    from softbody_app.core.preflight import check_scene

    scene = scene_from_dict({"bodies": [{"n": 3, "size": 1.0, "center": [0.0, 0.0, 0.0]},
                                        {"shape": "sphere", "radius": 1.0, "spacing": 3.0,
                                         "center": [5.0, 5.0, 0.0]}], "colliders": []})
    with pytest.raises(SceneError, match=r"^bodies\[1\]\.spacing: 3 m leaves no lattice inside"):
        check_scene(scene)
