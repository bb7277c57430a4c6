"""Scenes of several bodies drawn: each body in its own colour, a mesh body as its own surface.

Measured on pictures: the star drawn through its embedding covers different pixels than its
voxel surface, two bodies show two colours, and strain colouring is per body on one scale.
"""
from pathlib import Path

import numpy as np
import pytest

pv = pytest.importorskip("pyvista")

import softbody_app.meshes  # noqa: E402,F401  (registers the mesh reader with the core)
from softbody_app.cli.main import main  # noqa: E402
from softbody_app.core import Simulation, build_model, load_scene  # noqa: E402
from softbody_app.core.scene import Camera  # noqa: E402
from softbody_app.render import DisplayOptions, SceneView, make_plotter  # noqa: E402
from softbody_app.render.body_surface import PALETTE  # noqa: E402

pytestmark = pytest.mark.usefixtures("close_plotters")  # tests/conftest.py

STAR = Path(__file__).resolve().parents[1] / "assets" / "meshes" / "gummy_star.ply"
SIZE = (240, 180)
CAMERA = Camera(position=(0.0, 3.0, 14.0), focal_point=(0.0, 2.0, 0.0), view_up=(0.0, 1.0, 0.0))

STAR_BODY = f"""
[[bodies]]
shape = "mesh"
file = "{STAR.as_posix()}"
spacing = 0.2
scale = 2.0
center = [{{x}}, 2.5, 0.0]
"""
CUBE_BODY = """
[[bodies]]
shape = "cube"
n = 4
size = 1.6
center = [{x}, 2.0, 0.0]
"""
TAIL = """
[[colliders]]
type = "plane"

[solver]
integrator = "explicit-euler"
dt = 0.0004      # the star's density material at 0.2 m spacing is stable below 0.47 ms
"""


def scene_file(tmp_path, *bodies):
    path = tmp_path / "scene.toml"
    path.write_text("".join(bodies) + TAIL)
    return path


def shot(model, options=None):
    plotter = make_plotter(SIZE, anti_aliasing=False)
    view = SceneView(plotter, model, options or DisplayOptions(show_text=False), camera=CAMERA)
    plotter.render()
    return view, plotter, plotter.screenshot(return_img=True).astype(int)


def color_mask(image, color):
    """Pixels within a shading band of a body colour: hue close to it, not the grey floor."""
    rgb = np.array(pv.Color(color).int_rgb, float)
    pixel = image[..., :3].astype(float)
    # compare directions in colour space (shading scales brightness) and require saturation
    cos = (pixel @ rgb) / (np.linalg.norm(pixel, axis=-1) * np.linalg.norm(rgb) + 1e-9)
    saturation = pixel.max(axis=-1) - pixel.min(axis=-1)
    return (cos > 0.985) & (saturation > 60)


def test_mesh_body_is_drawn_as_its_own_surface_not_the_voxels(tmp_path):
    model = build_model(load_scene(scene_file(tmp_path, STAR_BODY.format(x=0.0))))
    (body,) = model.bodies
    assert body.shape == "mesh" and body.embedding is not None
    view, plotter, image = shot(model)
    mesh = view.surfaces[0]
    # the drawn surface is the user's mesh at rest: its vertices, its triangles
    assert mesh.n_points == len(body.embedding.vertices)
    assert np.allclose(mesh.points, body.embedding.vertices, atol=1e-5)
    assert mesh.n_cells == len(body.embedding.faces)
    star = color_mask(image, PALETTE[0])
    assert star.sum() > 1500                                   # not blank: the star is there
    # the same body drawn by its voxel quads covers other pixels
    voxels = SceneView(make_plotter(SIZE, anti_aliasing=False), _without_embedding(model),
                       DisplayOptions(show_text=False), camera=CAMERA)
    voxels.plotter.render()
    voxel_image = voxels.plotter.screenshot(return_img=True).astype(int)
    cubes = color_mask(voxel_image, PALETTE[0])
    assert cubes.sum() > 1000
    assert (star ^ cubes).sum() > 0.15 * star.sum()
    assert pv.compare_images(image.astype(np.uint8), voxel_image.astype(np.uint8)) > 100


def _without_embedding(model):
    """The same model with the mesh body's embedding dropped (drawn by its lattice quads)."""
    import dataclasses

    bodies = tuple(dataclasses.replace(b, embedding=None) for b in model.bodies)
    return dataclasses.replace(model, bodies=bodies)


def test_the_drawn_star_follows_the_lattice_while_it_falls(tmp_path):
    sim = Simulation.from_scene(load_scene(scene_file(tmp_path, STAR_BODY.format(x=0.0))))
    plotter = make_plotter(SIZE, anti_aliasing=False)
    view = SceneView(plotter, sim.model, DisplayOptions(show_text=False, color="speed"), camera=CAMERA)
    emb = sim.model.bodies[0].embedding
    sim.step(750)
    view.update(sim.state)
    drawn = np.einsum("vk,vkd->vd", emb.weights, sim.state.x[emb.cells])
    assert np.allclose(view.surfaces[0].points, drawn, atol=1e-5)
    # it fell g t^2 / 2 = 0.44 m in 0.3 s, drawn surface and all
    drop = emb.vertices[:, 1].mean() - np.asarray(view.surfaces[0].points)[:, 1].mean()
    assert drop == pytest.approx(0.5 * 9.8 * 0.3 ** 2, rel=0.05)
    speed = np.linalg.norm(sim.state.v, axis=1)
    assert np.allclose(view.surfaces[0].point_data["speed (m/s)"],
                       np.einsum("vk,vk->v", emb.weights, speed[emb.cells]), rtol=1e-5)


def test_two_bodies_get_two_colours_and_one_colour_scale(tmp_path):
    path = scene_file(tmp_path, CUBE_BODY.format(x=-2.5), STAR_BODY.format(x=2.0))
    model = build_model(load_scene(path))
    assert [b.shape for b in model.bodies] == ["cube", "mesh"]
    view, plotter, image = shot(model)
    assert len(view.surfaces) == 2 and len(view.surface_actors) == 2
    first, second = color_mask(image, PALETTE[0]), color_mask(image, PALETTE[1])
    assert first.sum() > 300 and second.sum() > 300
    # the cube is on the left, the star on the right
    assert np.nonzero(first)[1].mean() < SIZE[0] / 2 < np.nonzero(second)[1].mean()
    # strain: both bodies coloured from the same field on one scale, one scalar bar
    sim = Simulation.from_scene(load_scene(path))
    view.set_options(DisplayOptions(show_text=False, color="strain"))
    sim.step(500)
    view.update(sim.state)
    strain = view.fields.strain(sim.state.x)
    for body, mesh, actor in zip(view.body_surfaces, view.surfaces, view.surface_actors):
        assert np.allclose(mesh.point_data["strain"], body.values(strain), atol=1e-6)
        assert tuple(actor.mapper.scalar_range) == (0.0, 0.15)
    assert len(plotter.scalar_bars) == 1
    assert view.body_of_actor(view.surface_actors[1]) == 1


def test_softbody_render_draws_every_body(tmp_path):
    path = scene_file(tmp_path, CUBE_BODY.format(x=-2.5), STAR_BODY.format(x=2.0))
    still = tmp_path / "two.png"
    assert main(["render", "--scene", str(path), "--size", "240x180", "--at", "0", "--no-text",
                 "--camera-position", "0,3,14", "--camera-focal-point", "0,2,0",
                 "--screenshot", str(still)]) == 0
    import imageio.v3 as iio
    image = iio.imread(still).astype(int)
    assert color_mask(image, PALETTE[0]).sum() > 300 and color_mask(image, PALETTE[1]).sum() > 300
