"""Screen to world for the hand (offscreen, no Qt): the particle under a display point, and
the drag plane through a point facing the camera."""
import numpy as np
import pytest

from softbody_app.core import Simulation, load_preset
from softbody_app.render.picking import drag_point, pick_particle, view_direction, world_to_display
from softbody_app.render.view import DisplayOptions, SceneView, make_plotter

pytestmark = pytest.mark.usefixtures("close_plotters")


@pytest.fixture
def scene_view():
    sim = Simulation.from_scene(load_preset("plane").with_values({"body.n": 4}))
    plotter = make_plotter((400, 300), anti_aliasing=False)
    view = SceneView(plotter, sim.model, camera=None)
    plotter.render()
    return sim, plotter, view


def _front_particles(sim, plotter):
    """Particles nearest the camera (on the visible side of the cube)."""
    x = sim.state.x
    camera = np.asarray(plotter.camera_position[0])
    distance = np.linalg.norm(x - camera, axis=1)
    return np.argsort(distance)[:4]


def test_pick_returns_the_particle_under_the_cursor_or_none_off_the_body(scene_view):
    sim, plotter, view = scene_view
    x = sim.state.x
    for p in _front_particles(sim, plotter):
        # a point just inside the surface next to the particle, toward the cube's centre
        inner = x[p] + 0.1 * (x.mean(axis=0) - x[p])
        assert pick_particle(plotter, view, *world_to_display(plotter, inner), x) == p
    assert pick_particle(plotter, view, 2.0, 298.0, x) is None  # the sky in the top corner


def test_pick_works_on_the_particles_when_the_surface_is_hidden(scene_view):
    sim, plotter, view = scene_view
    view.set_options(DisplayOptions(surface=False, particles=True))
    plotter.render()
    x = sim.state.x
    p = int(_front_particles(sim, plotter)[0])
    assert pick_particle(plotter, view, *world_to_display(plotter, x[p]), x) == p


def test_drag_point_lies_on_the_camera_facing_plane_under_the_cursor(scene_view):
    sim, plotter, view = scene_view
    anchor = sim.state.x[0]
    for dx, dy in ((0.0, 0.0), (40.0, -25.0), (-70.0, 60.0)):
        cursor = world_to_display(plotter, anchor) + (dx, dy)
        point = drag_point(plotter, *cursor, anchor)
        assert float((point - anchor) @ view_direction(plotter)) == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(world_to_display(plotter, point), cursor, atol=1e-6)
