"""Mesh bodies sized before any allocation (issue 29): the memory estimate comes from the
surface's volume and lattice box, not from building the springs; a scale that overflows the
lattice box or float64, and a surface that encloses no volume, are one line naming the cause."""
from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np
import pytest

pv = pytest.importorskip("pyvista")

import softbody_app.meshes  # noqa: E402,F401  (installs the mesh reader and sizer)
from softbody_app.core import bodies, lattice, preflight  # noqa: E402
from softbody_app.core.errors import SceneError  # noqa: E402
from softbody_app.core.scene import scene_from_dict  # noqa: E402

STAR = str(Path(__file__).resolve().parents[1] / "assets" / "meshes" / "gummy_star.ply")


def mesh_scene(file=STAR, **body):
    return scene_from_dict({"bodies": [{"shape": "mesh", "file": file, **body}], "colliders": []})


def test_a_fine_mesh_is_sized_without_building_its_lattice_or_springs():
    """spacing 0.00675 m fills the star with 2.8 million particles and ~45 million springs
    (counting them by building them took over 6 GB); the estimate must stay far below the
    body's own size and still refuse it on a machine that cannot hold it."""
    scene = mesh_scene(spacing=0.00675)
    tracemalloc.start()
    try:
        found = preflight.estimate(scene)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert 2.7e6 < found.particles < 2.9e6 and found.springs > 13 * found.particles
    assert peak < 100e6, peak   # the particles' positions alone would be 67 MB
    with pytest.raises(SceneError) as caught:
        preflight.check_memory(scene, available=2 * 10 ** 9)
    message = str(caught.value)
    assert "spacing" in message and "GB" in message and "\n" not in message


def test_the_estimate_from_the_volume_agrees_with_the_filled_lattice():
    """Above the count-by-formula threshold the particles are volume / h^3 and the springs at
    most one per offset per particle: within 2 % of the fill, and never fewer springs."""
    spec = mesh_scene(spacing=0.01).bodies[0]
    volume, box = bodies.mesh_extent(spec, "body")
    assert box > preflight._COUNT_BY_FORMULA          # the formula path is the one tested
    particles, springs = preflight.body_counts(spec)
    coords = bodies.layout(spec, "body").lattice
    exact = sum(bodies.lattice_spring_count(coords, o) for o in lattice.SPRING_OFFSETS.values())
    assert abs(particles - len(coords)) < 0.02 * len(coords)
    assert exact <= springs < 1.1 * exact


def test_spring_counting_matches_the_springs_built():
    coords = bodies.sphere_lattice(1.0, 0.2)
    for offsets in lattice.SPRING_OFFSETS.values():
        assert bodies.lattice_spring_count(coords, offsets) == len(bodies.lattice_springs(coords, offsets))


@pytest.mark.parametrize("scale", [1e200, 1e300, 1e20])
def test_a_huge_scale_is_refused_naming_spacing_and_scale(scale):
    scene = mesh_scene(spacing=0.5, scale=scale)
    with pytest.raises(SceneError) as caught:
        preflight.check_scene(scene)
    message = str(caught.value)
    assert "body.spacing" in message or "bodies[0].spacing" in message, message
    assert "scale" in message and "\n" not in message


@pytest.mark.parametrize("scale", [1e308, 1e200])
def test_a_scale_past_float64_or_the_lattice_cap_is_refused_by_the_builder_too(scale):
    with pytest.raises(SceneError, match="overflow|lattice box") as caught:
        bodies.layout(mesh_scene(spacing=0.5, scale=scale).bodies[0], "body")
    assert "\n" not in str(caught.value)


def _flat_box(path):
    pv.Box(bounds=(0, 1, 0, 1, 0, 0)).triangulate().save(str(path))


def _collinear(path):
    points = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0.0]])
    faces = np.hstack([[3, 0, 1, 2], [3, 0, 3, 1], [3, 1, 3, 2], [3, 2, 3, 0]])
    pv.PolyData(points, faces).save(str(path))


@pytest.mark.parametrize("make, name", [(_flat_box, "flat.stl"), (_collinear, "line.ply")])
def test_a_surface_enclosing_no_volume_says_so_not_a_spacing(tmp_path, make, name):
    make(tmp_path / name)
    for check in (preflight.check_scene, lambda s: bodies.layout(s.bodies[0], "body")):
        with pytest.raises(SceneError) as caught:
            check(mesh_scene(file=str(tmp_path / name), spacing=0.1))
        message = str(caught.value)
        assert "encloses no volume" in message and "spacing <" not in message, message


def test_pinned_beyond_a_mesh_bodys_particles_is_refused_naming_the_key():
    scene = mesh_scene(spacing=0.2, scale=2.0, center=[0, 4, 0], pinned=[5000])
    count = len(bodies.layout(scene.bodies[0], "body").lattice)
    assert count < 5000
    with pytest.raises(SceneError, match=rf"body\.pinned: particle indices must be < {count}"):
        preflight.check_scene(scene)
