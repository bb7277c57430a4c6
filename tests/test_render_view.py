"""SceneView: drawn geometry equals physics geometry, in-place updates, per-particle fields, framing."""
import numpy as np
import pytest

pv = pytest.importorskip("pyvista")

from softbody_app.core import Simulation, build_model, load_preset  # noqa: E402
from softbody_app.core.colliders import Bowl, Plane, Sphere  # noqa: E402
from softbody_app.render import DisplayOptions, SceneView, info_text, make_plotter  # noqa: E402
from softbody_app.render.body_fields import BodyFields, speed_range  # noqa: E402


pytestmark = pytest.mark.usefixtures("close_plotters")  # tests/conftest.py

SIZE = (160, 120)
PRESETS = ["plane", "tilted-plane", "sphere", "bowl", "free"]


@pytest.fixture
def plotter():
    p = make_plotter(SIZE)
    yield p
    p.close()


def small(name, **values):
    return load_preset(name).with_values({"body.n": 4, **values})


# --- drawn geometry == physics geometry ------------------------------------------------
@pytest.mark.parametrize("name", ["plane", "tilted-plane", "sphere", "bowl"])
def test_drawn_colliders_lie_on_the_physics_surfaces(plotter, name):
    scene = small(name)
    view = SceneView(plotter, build_model(scene), camera=scene.camera)
    assert len(view.collider_meshes) == len(scene.colliders)
    for collider, mesh in view.collider_meshes:
        pts = np.asarray(mesh.points, dtype=float)
        if isinstance(collider, Plane):
            # every drawn point on the plane, and the drawn square is size x size m
            assert np.abs(collider.signed_distance(pts)).max() < 1e-5
            assert mesh.area == pytest.approx(collider.size ** 2, rel=1e-6)
            cell_normals = mesh.compute_normals(cell_normals=True, point_normals=False)["Normals"]
            assert np.allclose(np.abs(cell_normals @ np.asarray(collider.normal)), 1.0, atol=1e-6)
        elif isinstance(collider, Sphere):
            r = np.linalg.norm(pts - np.asarray(collider.center), axis=1)
            assert np.abs(r - collider.radius).max() < 1e-5 * collider.radius
            assert np.abs(collider.signed_distance(pts)).max() < 1e-4
        else:
            assert isinstance(collider, Bowl)
            c = np.asarray(collider.center)
            r = np.linalg.norm(pts - c, axis=1)
            assert np.abs(r - collider.radius).max() < 1e-5 * collider.radius
            assert pts[:, 1].max() <= c[1] + 1e-5            # open on top: nothing above the rim
            assert pts[:, 1].min() == pytest.approx(c[1] - collider.radius, abs=1e-4)  # has a bottom
            # the lower hemisphere's area is 2 pi r^2 (tessellation loses a little)
            assert mesh.area == pytest.approx(2 * np.pi * collider.radius ** 2, rel=0.01)
            assert np.isfinite(collider.signed_distance(pts - 1e-3 * (pts - c))).all()


def test_reference_terrain_numbers_are_drawn(plotter):
    """The reference scene's terrains: plane at y = -1, tilted plane y = -x, ball r = 3, bowl r = 7."""
    cases = {"plane": lambda p: p[:, 1] + 1.0, "tilted-plane": lambda p: p[:, 1] + p[:, 0]}
    for name, residual in cases.items():
        view = SceneView(plotter, build_model(small(name)))
        pts = np.asarray(view.collider_meshes[0][1].points)
        assert np.abs(residual(pts)).max() < 1e-5
        view.remove()
    view = SceneView(plotter, build_model(small("sphere")))
    ball = np.asarray(view.collider_meshes[0][1].points)
    assert np.linalg.norm(ball - [0, -1, 0], axis=1) == pytest.approx(3.0, abs=1e-5)
    view.remove()
    view = SceneView(plotter, build_model(small("bowl")))
    bowl = np.asarray(view.collider_meshes[0][1].points)
    assert np.linalg.norm(bowl - [2, 7, 1], axis=1) == pytest.approx(7.0, abs=1e-4)
    assert bowl[:, 1].max() <= 7.0 + 1e-5


# --- in-place updates -------------------------------------------------------------------
def test_update_is_in_place_and_keeps_the_actor_count(plotter):
    scene = small("plane")
    sim = Simulation.from_scene(scene)
    options = DisplayOptions(springs=frozenset({"structural", "shear", "bending"}), particles=True,
                             color="speed")
    view = SceneView(plotter, sim.model, options, camera=scene.camera, info=info_text(sim))
    plotter.render()
    count = len(plotter.renderer.actors)
    surface = view.surface
    for _ in range(5):
        sim.step(60)
        view.update(sim.state, info_text(sim))
        plotter.render()
        assert len(plotter.renderer.actors) == count
        assert view.surface is surface
        # the drawn mesh holds this frame's positions and speeds
        assert np.allclose(surface.points, sim.state.x[view.fields.surface_ids], atol=1e-5)
        assert np.allclose(view.particles.points, sim.state.x, atol=1e-5)
        speed = np.linalg.norm(sim.state.v, axis=1)[view.fields.surface_ids]
        assert np.allclose(surface.point_data["speed (m/s)"], speed, rtol=1e-5)
    assert sim.state.v[:, 1].min() < -2.5  # it really fell: g t = 2.94 m/s after 0.3 s


def test_set_options_toggles_without_leaking_actors(plotter):
    scene = small("bowl")
    empty = len(plotter.renderer.actors)
    view = SceneView(plotter, build_model(scene), camera=scene.camera)
    plain = len(plotter.renderer.actors)
    for color in ("strain", "speed", "none", "strain", "none"):
        view.set_options(DisplayOptions(color=color, particles=True, springs=frozenset({"shear"})))
    view.set_options(DisplayOptions())
    assert len(plotter.renderer.actors) == plain
    assert not view._particle_actor.GetVisibility()
    assert not any(a.GetVisibility() for a in view._spring_actors.values())
    view.remove()
    assert len(plotter.renderer.actors) == empty


def test_colour_range_is_fixed_and_can_be_set(plotter):
    """The scalar range stays put frame after frame (no flicker) unless the options change it."""
    scene = small("free")
    sim = Simulation.from_scene(scene)
    view = SceneView(plotter, sim.model, DisplayOptions(color="strain"))
    for _ in range(3):
        sim.step(50)
        view.update(sim.state)
        assert tuple(view._surface_actor.mapper.scalar_range) == (0.0, 0.15)
    view.set_options(DisplayOptions(color="strain", color_range=(0.0, 0.01)))
    assert tuple(view._surface_actor.mapper.scalar_range) == (0.0, 0.01)
    view.set_options(DisplayOptions(color="speed"))
    assert tuple(view._surface_actor.mapper.scalar_range) == view.speed_range
    with pytest.raises(ValueError, match="color_range"):
        DisplayOptions(color="speed", color_range=(2.0, 1.0))


def test_display_options_reject_unknown_names():
    with pytest.raises(ValueError, match="springs"):
        DisplayOptions(springs=frozenset({"struct"}))
    with pytest.raises(ValueError, match="color"):
        DisplayOptions(color="stress")


# --- per-particle fields ----------------------------------------------------------------
def test_strain_of_a_uniform_stretch_is_the_stretch():
    """Scaling the rest lattice by 1.1 about its centre stretches every spring by 10 %."""
    model = build_model(small("free", **{"body.rotation": 17.0}))
    fields = BodyFields(model)
    x0 = np.asarray(model.rest_positions)
    c = x0.mean(axis=0)
    assert np.allclose(fields.strain(c + 1.1 * (x0 - c)), 0.1, atol=1e-12)
    assert np.allclose(fields.strain(c + 0.8 * (x0 - c)), 0.2, atol=1e-12)
    # a rigid rotation changes no spring length
    a = np.radians(40.0)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    assert np.abs(fields.strain(c + (x0 - c) @ rot.T)).max() < 1e-12


def test_strain_of_one_stretched_spring_is_shared_by_its_two_ends():
    model = build_model(small("free", **{"body.rotation": 0.0}))
    fields = BodyFields(model)
    x = np.asarray(model.rest_positions).copy()
    # move particle 0 (a corner) outwards along -x by 10 % of the spacing: only its springs change
    spacing = model.size / (model.n - 1)
    x[0, 0] -= 0.1 * spacing
    strain = fields.strain(x)
    far = np.ones(len(x), bool)
    far[np.unique(model.spring_ends[(model.spring_ends == 0).any(axis=1)])] = False
    assert np.abs(strain[far]).max() < 1e-12
    assert strain[0] > 0.0


def test_vertex_normals_of_the_rest_cube_are_face_normals():
    model = build_model(small("free", **{"body.rotation": 0.0, "body.center": [0.0, 0.0, 0.0]}))
    fields = BodyFields(model)
    pts = fields.surface_points(np.asarray(model.rest_positions))
    normals = fields.vertex_normals(pts)
    half = model.size / 2
    on_face = np.isclose(np.abs(pts), half)
    face = on_face.sum(axis=1) == 1          # inside a face, off every edge
    expected = np.where(on_face, np.sign(pts), 0.0)
    assert np.allclose(normals[face], expected[face], atol=1e-12)
    corner = on_face.sum(axis=1) == 3        # corners point along the diagonal by symmetry
    assert corner.sum() == 8
    assert np.allclose(normals[corner], np.sign(pts[corner]) / np.sqrt(3), atol=1e-12)


def test_speed_colour_range_bounds_the_speeds_reached():
    scene = small("plane", **{"solver.duration": 2.0})
    sim = Simulation.from_scene(scene)
    top = speed_range(sim.model)[1]
    fastest = 0.0
    for _ in range(40):
        sim.step(50)
        fastest = max(fastest, np.linalg.norm(sim.state.v, axis=1).max())
    # the range: free fall of the top particle (y = 12.15 m) to the plane (y = -1 m),
    # sqrt(2 g 13.15) = 16.05 m/s, rounded up to 17; the fastest particle really reaches 11.7 m/s
    assert 10.0 < fastest <= top <= 2 * fastest


# --- camera -------------------------------------------------------------------------------
def _display(renderer, point):
    renderer.SetWorldPoint(*point, 1.0)
    renderer.WorldToDisplay()
    return np.array(renderer.GetDisplayPoint()[:2])


@pytest.mark.parametrize("name", PRESETS)
def test_auto_framing_keeps_the_action_in_view(plotter, name):
    view = SceneView(plotter, build_model(small(name)), camera=None)
    plotter.render()
    lo, hi = view.action_bounds()
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    screen = np.array([_display(plotter.renderer, c) for c in corners])
    assert (screen >= 0).all() and (screen[:, 0] <= SIZE[0]).all() and (screen[:, 1] <= SIZE[1]).all()
    # and the action fills a fair part of the frame, not a speck in the middle
    extent = screen.max(axis=0) - screen.min(axis=0)
    assert max(extent[0] / SIZE[0], extent[1] / SIZE[1]) > 0.5


def test_scene_camera_fields_are_used(plotter):
    scene = small("plane")
    SceneView(plotter, build_model(scene), camera=scene.camera)
    position, focal, up = plotter.camera_position
    assert np.allclose(position, scene.camera.position)
    assert np.allclose(focal, scene.camera.focal_point)
    assert np.allclose(up, scene.camera.view_up)


def test_shadow_lies_on_the_plane_and_darkens_as_the_cube_lands(plotter):
    scene = small("plane")
    sim = Simulation.from_scene(scene)
    view = SceneView(plotter, sim.model, camera=scene.camera)
    (plane, shadow, actor), = view._shadows
    high = np.array(actor.prop.color.float_rgb)
    assert np.allclose(plane.signed_distance(np.asarray(shadow.points, float)), 0.02, atol=1e-5)
    sim.advance(3.5)                     # at rest on the plane
    view.update(sim.state)
    low = np.array(actor.prop.color.float_rgb)
    assert np.allclose(plane.signed_distance(np.asarray(shadow.points, float)), 0.02, atol=1e-5)
    # the shadow's footprint is the cube's: its xz extent matches the resting cube's
    x = sim.state.x
    assert np.allclose(np.asarray(shadow.points)[:, [0, 2]].min(axis=0), x[:, [0, 2]].min(axis=0), atol=1e-5)
    # lowest particle 6.9 m up at t = 0 gives a faint shadow; at contact it is darkest
    assert (low < high - 0.1).all()
