"""Pictures with numbers: where the cube is drawn, and a stored reference frame.

The reference image was made with (run from the repository root):

    softbody render --preset bowl --n 4 --size 160x120 --at 0 \
        --screenshot tests/reference_images/bowl_n4_160x120_t0.png
"""
from pathlib import Path

import numpy as np
import pytest

pv = pytest.importorskip("pyvista")
iio = pytest.importorskip("imageio.v3")

from vtkmodules.vtkRenderingCore import vtkWorldPointPicker  # noqa: E402

from softbody_app.cli.main import main  # noqa: E402
from softbody_app.core import Simulation, load_preset  # noqa: E402
from softbody_app.core.scene import Camera  # noqa: E402
from softbody_app.render import DisplayOptions, SceneView, make_plotter  # noqa: E402


pytestmark = pytest.mark.usefixtures("close_plotters")  # tests/conftest.py

REFERENCE = Path(__file__).parent / "reference_images" / "bowl_n4_160x120_t0.png"
REFERENCE_ARGS = ["--preset", "bowl", "--n", "4", "--size", "160x120"]


def cube_mask(image):
    """Pixels of the red jelly: red well above green and blue (planes, bowl, sky are not)."""
    rgb = image[..., :3].astype(int)
    return (rgb[..., 0] > 70) & (rgb[..., 0] - rgb[..., 1] > 50) & (rgb[..., 0] - rgb[..., 2] > 50)


def world_point(renderer, row, col, height):
    """The 3D point (m) drawn at an image pixel, from the z-buffer."""
    picker = vtkWorldPointPicker()
    picker.Pick(col, height - 1 - row, 0, renderer)
    return np.array(picker.GetPickPosition())


def plane_shot(at, low_camera=False):
    """(image, mask of plane pixels, plotter, sim) of the plane preset (n = 4) at time ``at`` s
    (``at="rest"``: the first half second after landing, t >= 2 s, at which every particle is
    slower than 0.1 m/s).

    ``low_camera``: look horizontally at the cube from 0.5 m above the plane (y = -0.5 m), 16 m
    away, so that the plane is a band below the horizon (the middle row); else auto-framing.
    """
    scene = load_preset("plane").with_values({"body.n": 4})
    sim = Simulation.from_scene(scene)
    if at == "rest":
        while (sim.time < 2.0 or np.abs(sim.state.v).max() >= 0.1) and sim.time < 15.0:
            sim.advance(0.5)
    else:
        sim.step(int(round(at / sim.dt)))
    camera = None
    if low_camera:
        c = sim.state.x.mean(axis=0)
        camera = Camera(position=(c[0], -0.5, c[2] + 16.0), focal_point=(c[0], -0.5, c[2]),
                        view_up=(0.0, 1.0, 0.0))
    plotter = make_plotter((200, 150))
    view = SceneView(plotter, sim.model, DisplayOptions(show_text=False), camera=camera)
    view.update(sim.state)
    plotter.render()
    image = plotter.screenshot(return_img=True)
    # plane pixels: paint the plane flat pure green, hide the cube, render again
    view._surface_actor.SetVisibility(False)
    for actor in view.collider_actors:
        actor.prop.color = (0.0, 1.0, 0.0)
        actor.prop.lighting = False
    plotter.render()
    flat = plotter.screenshot(return_img=True).astype(int)
    plane = (flat[..., 1] > 200) & (flat[..., 0] < 60) & (flat[..., 2] < 60)
    view._surface_actor.SetVisibility(True)
    for actor in view.collider_actors:
        actor.SetVisibility(False)  # the picker below must hit the cube, not the plane in front
    plotter.render()
    return image, plane, plotter, sim


def test_cube_at_rest_is_drawn_on_top_of_the_plane():
    image, plane, plotter, sim = plane_shot(at="rest", low_camera=True)
    assert np.abs(sim.state.v).max() < 0.1            # at rest on the plane (about 6 s)
    cube = cube_mask(image)
    assert cube.sum() > 500 and plane.sum() > 2000
    rows = np.nonzero(cube)[0]
    plane_rows = np.nonzero(plane)[0]
    # the plane lies below the horizon (row 75); the cube's pixels sit above the plane's
    assert plane_rows.min() >= 74
    assert rows.mean() < plane_rows.mean() - 20
    # ... and only its bottom edge, 0.5 m below the eye at 16 m (about 10 rows), dips below the horizon
    assert (rows > 75).mean() < 0.25
    assert rows.max() <= 75 + 14
    # the lowest cube pixel is a 3D point on the plane (y = -1 m), within a lattice spacing
    r, c = np.argwhere(cube)[np.argmax(rows)]
    bottom = world_point(plotter.renderer, r, c, image.shape[0])
    assert bottom[1] == pytest.approx(-1.0, abs=0.4)
    plotter.close()


def test_falling_cube_is_drawn_in_the_air():
    """The same measurement at t = 0: the lowest cube pixel is far above the plane."""
    image, plane, plotter, sim = plane_shot(at=0.0)
    cube = cube_mask(image)
    r, c = np.argwhere(cube)[np.argmax(np.argwhere(cube)[:, 0])]
    bottom = world_point(plotter.renderer, r, c, image.shape[0])
    y = sim.state.x[:, 1]
    assert y.min() - 0.2 < bottom[1] < y.max()       # a point of the cube, 5.85 m .. 12.1 m
    assert bottom[1] > 5.0                             # far above the plane at y = -1 m
    plotter.close()


def test_first_frame_matches_the_reference(tmp_path):
    still = tmp_path / "first.png"
    assert main(["render", *REFERENCE_ARGS, "--at", "0", "--screenshot", str(still)]) == 0
    # EGL (no DISPLAY) and GLX on Xvfb both give 0; the cube 0.2 s later (20 cm lower) gives 77
    assert pv.compare_images(str(REFERENCE), str(still)) < 20
    video = tmp_path / "v.mp4"
    assert main(["render", *REFERENCE_ARGS, "--duration", "0.1", "--output", str(video)]) == 0
    first = iio.imread(video, index=0)
    # H.264 compression alone costs about 56 (the cube 0.2 s later costs 77 even without it)
    assert pv.compare_images(str(REFERENCE), first) < 65


def test_reference_comparison_notices_a_moved_cube(tmp_path):
    later = tmp_path / "later.png"
    assert main(["render", *REFERENCE_ARGS, "--at", "0.3", "--screenshot", str(later)]) == 0
    assert pv.compare_images(str(REFERENCE), str(later)) > 65
