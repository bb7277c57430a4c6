"""softbody_app.meshes.mesh_reader through build_model: a mesh body is placed, scaled and
filled as its scene says, and drawn exactly where its surface is."""
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyvista")

import softbody_app.meshes as meshes  # noqa: E402
from softbody_app.core import bodies, build_model, load_scene  # noqa: E402
from softbody_app.core.errors import SceneError  # noqa: E402
from softbody_app.meshes.surface import signed_volume  # noqa: E402

STAR = Path(__file__).resolve().parents[1] / "assets" / "meshes" / "gummy_star.ply"


def star_scene(tmp_path, file="meshes/star.ply", extra="", spacing=0.2):
    (tmp_path / "meshes").mkdir(exist_ok=True)
    shutil.copy(STAR, tmp_path / "meshes" / "star.ply")
    path = tmp_path / "scene.toml"
    path.write_text(f"""
[[bodies]]
shape = "mesh"
file = "{file}"
spacing = {spacing}
scale = 2.0
center = [1.0, 7.0, -2.0]
{extra}
""")
    return load_scene(path)


def test_importing_meshes_installs_the_reader():
    assert bodies._default_mesh_reader is meshes.mesh_reader


def test_mesh_body_is_centred_scaled_filled_and_embedded(tmp_path):
    model = build_model(star_scene(tmp_path, extra="density = 500.0"))   # file relative to the scene
    (body,) = model.bodies
    file_vertices, file_faces = meshes.read_mesh(STAR)
    drawn = body.embedding.vertices
    # the bounding box centre of the drawn surface is the body's centre; scale 2
    assert (drawn.min(axis=0) + drawn.max(axis=0)) / 2 == pytest.approx([1.0, 7.0, -2.0], abs=1e-9)
    assert np.ptp(drawn, axis=0) == pytest.approx(2.0 * np.ptp(file_vertices, axis=0), rel=1e-9)
    # the embedding reproduces the drawn surface from the rest particles (global ids)
    assert body.embedding.cells.min() >= body.start and body.embedding.cells.max() < body.stop
    assert np.abs(body.embedding.positions(model.rest_positions) - drawn).max() < 1e-9
    # particles fill the surface: inside its box, as many as the enclosed volume holds
    x = model.rest_positions[body.start:body.stop]
    assert (x.min(axis=0) > drawn.min(axis=0)).all() and (x.max(axis=0) < drawn.max(axis=0)).all()
    volume = 8.0 * signed_volume(file_vertices, file_faces)
    assert body.volume == pytest.approx(volume, rel=1e-9)
    assert len(x) == pytest.approx(volume / 0.2 ** 3, rel=0.1)
    # a density body weighs density times the enclosed volume
    assert model.mass.sum() == pytest.approx(500.0 * volume, rel=1e-9)


def test_a_quarter_turn_about_the_centre_keeps_the_centre(tmp_path):
    model = build_model(star_scene(tmp_path, extra="rotation = 90.0\nrotation_axis = [0.0, 0.0, 1.0]"))
    drawn = model.bodies[0].embedding.vertices
    assert (drawn.min(axis=0) + drawn.max(axis=0)) / 2 == pytest.approx([1.0, 7.0, -2.0], abs=1e-9)
    file_vertices, _ = meshes.read_mesh(STAR)
    extent = 2.0 * np.ptp(file_vertices, axis=0)
    assert np.ptp(drawn, axis=0) == pytest.approx(extent[[1, 0, 2]], rel=1e-9)   # x and y swapped


def test_mesh_errors_reach_the_user_as_one_line(tmp_path):
    with pytest.raises(SceneError) as info:
        build_model(star_scene(tmp_path, file="meshes/missing.stl"))
    message = str(info.value)
    assert "\n" not in message and "missing.stl" in message and "no such file" in message
    with pytest.raises(SceneError, match=r"star.ply: no lattice point inside at spacing 3 m; .* use spacing <"):
        build_model(star_scene(tmp_path, spacing=3.0))
