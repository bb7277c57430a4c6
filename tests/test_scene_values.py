"""Values refused with the scene, before any work (issue 29): what the renderer or writer
would reject after the run, silent truncations and wrong results, and messages that must name
the key or flag the user typed; and issue 33's ``with_values`` [body_contact] bug."""
from __future__ import annotations

import math

import numpy as np
import pytest

from softbody_app.core import Simulation, build_model, load_preset, preflight, scene_from_dict
from softbody_app.core.colors import COLOR_NAMES, check_color
from softbody_app.core.errors import SceneError
from softbody_app.core.simulation import SPEED_LIMIT
from cli_helpers import cli


def one_line(code, err, *words):
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for word in words:
        assert word in err, (word, err)


def cube(**body):
    return {"shape": "cube", "n": 3, "center": [0, 3, 0], **body}


# --- values the renderer or writer would reject after the work ------------------------------
@pytest.mark.parametrize("color", ["notacolor", "#12", "#1234", "#12345g", "0.5"])
def test_a_colour_the_renderer_rejects_is_refused_with_the_scene(color):
    with pytest.raises(SceneError, match=r"bodies\[0\]\.color: must be a colour name") as caught:
        scene_from_dict({"bodies": [cube(color=color)]})
    assert repr(color) in str(caught.value)


@pytest.mark.parametrize("color", ["red", "SteelBlue", "light_blue", "tab:blue", "#a0b1c2", "#A0B1C2FF", "", "  "])
def test_colours_the_renderer_takes_are_accepted(color):
    assert scene_from_dict({"bodies": [cube(color=color)]}).body.color == color


def test_the_core_colour_names_are_exactly_what_the_renderer_takes():
    pv = pytest.importorskip("pyvista")
    from pyvista.plotting import colors

    for name in COLOR_NAMES:
        pv.Color(name)                     # raises where the list holds a name pyvista lacks
    known = set(colors._formatted_hex_colors) | set(colors._formatted_color_synonyms)
    assert known <= COLOR_NAMES
    for bad in ("notacolor", "#12", "redd"):
        with pytest.raises(ValueError):
            pv.Color(bad)
        with pytest.raises(SceneError):
            check_color("color", bad)


def test_a_mesh_file_name_with_a_nul_byte_is_refused_naming_the_key():
    with pytest.raises(SceneError, match=r"bodies\[0\]\.file: must be a file name without a NUL"):
        scene_from_dict({"bodies": [{"shape": "mesh", "file": "a\x00b.stl", "spacing": 0.1}]})


def test_pinned_beyond_a_spheres_particles_is_refused_before_the_run(capsys, tmp_path):
    """The scene knows only a bound of a sphere's count ((2k+1)^3 = 729 here, 365 exist); the
    preflight counts them, and the model builder refuses it too (it would pin the next body)."""
    sphere = {"shape": "sphere", "radius": 1.0, "center": [0, 3, 0], "pinned": [400]}
    scene = scene_from_dict({"bodies": [sphere, cube(center=[5, 3, 0])]})
    with pytest.raises(SceneError, match=r"bodies\[0\]\.pinned: particle indices must be < 365"):
        preflight.check_start(scene, SPEED_LIMIT)
    with pytest.raises(SceneError, match=r"bodies\[0\]\.pinned: .* < 365"):
        Simulation.from_scene(scene)
    path = tmp_path / "pinned.toml"
    path.write_text('[[bodies]]\nshape = "sphere"\nradius = 1.0\ncenter = [0, 3, 0]\npinned = [500]\n')
    code, _, err = cli(["simulate", "--scene", str(path), "--duration", "0.01",
                        "--output", str(tmp_path / "o.npz")], capsys)
    one_line(code, err, "body.pinned", "< 365")
    assert not (tmp_path / "o.npz").exists()


def test_pinned_within_a_spheres_particles_pins_that_particle():
    scene = scene_from_dict({"bodies": [{"shape": "sphere", "radius": 1.0, "center": [0, 3, 0],
                                         "pinned": [364]}]})
    sim = Simulation.from_scene(scene)
    start = sim.state.x[364].copy()
    sim.step(20)
    assert np.array_equal(sim.state.x[364], start) and not np.array_equal(sim.state.x[0], start)


@pytest.mark.parametrize("text", ["0,inf", "-inf,1", "nan,1", "0,nan"])
def test_render_colour_range_must_be_finite(capsys, tmp_path, text):
    code, _, err = cli(["render", "--color", "strain", f"--color-range={text}", "--duration", "0.01",
                        "--output", str(tmp_path / "o.gif")], capsys)
    assert code == 2 and "--color-range" in err and "finite" in err and "Traceback" not in err, err
    assert not (tmp_path / "o.gif").exists()


# --- silent wrong results -------------------------------------------------------------------
def test_an_empty_preset_name_is_refused_not_run_as_plane(capsys, tmp_path):
    code, _, err = cli(["simulate", "--preset", "", "--duration", "0.01",
                        "--output", str(tmp_path / "o.npz")], capsys)
    one_line(code, err, "--preset", "got ''")
    assert not (tmp_path / "o.npz").exists()


@pytest.mark.parametrize("center", [[0.1, 9.1, 0.1], [1.9, 10.9, 1.9]])
def test_a_sphere_collider_inside_a_body_is_detected(center):
    """A ball smaller than a lattice cell (0.44 m) holds no particle and no cell centre."""
    scene = scene_from_dict({"body": {"n": 10, "size": 4.0, "center": [0, 9, 0], "rotation": 0.0},
                             "colliders": [{"type": "sphere", "center": center, "radius": 0.1}]})
    with pytest.raises(SceneError, match=r"colliders\[0\] \(sphere .*\) lies inside the cube"):
        preflight.check_start(scene, SPEED_LIMIT)
    outside = scene.with_values({"colliders": [{"type": "sphere", "center": [0, 13, 0], "radius": 0.1}]})
    preflight.check_start(outside, SPEED_LIMIT)


@pytest.fixture(scope="module")
def small_model():
    return build_model(load_preset("plane").with_values({"body.n": 3}))


@pytest.mark.parametrize("pinned", [[1.7], [2.0], [True], ["1"], [1, 2.5]])
def test_pin_indices_that_are_not_integers_raise_instead_of_truncating(small_model, pinned):
    with pytest.raises(ValueError, match=r"pinned: particle indices must be integers in \[0, 26\]"):
        Simulation(small_model, pinned=pinned)
    sim = Simulation(small_model)
    with pytest.raises(ValueError, match="must be integers"):
        sim.pin(pinned)
    assert sim.pinned == []          # nothing was pinned on the way


def test_integer_pin_indices_of_any_integer_type_pin(small_model):
    sim = Simulation(small_model, pinned=np.array([1, 2], dtype=np.int32))
    sim.pin([np.int64(5)])
    assert sim.pinned == [1, 2, 5]


@pytest.mark.parametrize("dt", [math.inf, math.nan, 0.0, -1e-3])
def test_a_time_step_that_is_not_finite_and_positive_is_refused(small_model, dt):
    with pytest.raises(ValueError, match="dt: must be a number > 0"):
        Simulation(small_model, dt=dt)


@pytest.mark.parametrize("values, words", [
    ({"solver.dt.x": 1}, ["solver.dt.x", "solver.dt is a value"]),
    ({"solver.dt.x.y": 1}, ["solver.dt is a value"]),
    ({"bodies.x.n": 3}, ["there is no body x"]),
    ({"bodies.7.n": 3}, ["there is no body 7", "0..1"]),
    ({"colliders.2.radius": 1.0}, ["there is no collider 2"]),
    ({"bodies.0": 3}, ["bodies is a list"]),
])
def test_with_values_on_a_path_that_is_no_table_is_a_scene_error(values, words):
    with pytest.raises(SceneError) as caught:
        load_preset("two-cubes").with_values(values)
    for word in words:
        assert word in str(caught.value), str(caught.value)


# --- issue 33, item 8: [body_contact] values of zero survive with_values --------------------
@pytest.mark.parametrize("values", [{"friction": 0.0}, {"restitution": 0.0},
                                    {"friction": 0.0, "restitution": 0.0}])
def test_with_values_keeps_a_body_contact_of_zeros(values):
    scene = scene_from_dict({"bodies": [cube(), cube(center=[3, 3, 0])], "body_contact": values,
                             "contact": {"friction": 0.3, "restitution": 0.8}})
    changed = scene.with_values({"solver.dt": 0.002})
    assert changed.body_contact == scene.body_contact
    model = build_model(changed)
    for key, value in values.items():
        assert getattr(model.body_contact, key) == value      # not the [contact] 0.3 / 0.8


def test_simulate_flags_keep_a_scene_files_body_contact_friction_of_zero(tmp_path, capsys):
    from softbody_app.cli.main import build_parser
    from softbody_app.cli.scene_args import scene_from_args

    path = tmp_path / "frictionless.toml"
    path.write_text('[body_contact]\nfriction = 0.0\n\n[[bodies]]\nshape = "cube"\nn = 3\n'
                    'center = [0, 3, 0]\n\n[[bodies]]\nshape = "cube"\nn = 3\ncenter = [3, 3, 0]\n')
    args = build_parser().parse_args(["simulate", "--scene", str(path), "--dt", "0.002"])
    assert build_model(scene_from_args(args)).body_contact.friction == 0.0


# --- messages that name the flag the user typed --------------------------------------------
@pytest.mark.parametrize("flags, words", [
    (["--mass", "0"], ["--mass: ", "mass"]),
    (["--mass", "1"], ["--mass: "]),                # a material sphere: mass and density both
    (["--spring-k", "-1"], ["--spring-k: "]),
    (["--n", "1"], ["--n: "]),
    (["--n", "5"], ["--n: ", "not a key of a sphere body"]),
])
def test_a_flag_on_a_material_sphere_preset_names_the_flag(capsys, tmp_path, flags, words):
    code, _, err = cli(["simulate", "--preset", "jelly-ball", *flags, "--duration", "0.01",
                        "--output", str(tmp_path / "o.npz")], capsys)
    one_line(code, err, *words)


def test_render_cube_size_is_named_as_cube_size_not_the_frame_size(capsys, tmp_path):
    code, _, err = cli(["render", "--cube-size", "0", "--duration", "0.01",
                        "--output", str(tmp_path / "o.gif")], capsys)
    one_line(code, err, "--cube-size: ", "body.size")
    assert "--size:" not in err
    code, _, err = cli(["simulate", "--size", "0", "--duration", "0.01",
                        "--output", str(tmp_path / "o.npz")], capsys)
    one_line(code, err, "--size: ", "body.size")


@pytest.mark.parametrize("flags", [["--camera-view-up", "1e-9,0,0"], ["--camera-view-up", "0,0,1e120"],
                                   ["--gravity", "0,-1e-200,0"]])
def test_a_short_or_long_view_up_the_scene_allows_renders(capsys, tmp_path, flags):
    """The scene allows up vectors of length 1e-150 to 1e150; pyvista refused one under 1e-8
    (a traceback after the stepping), and the default up is -gravity."""
    still = tmp_path / "s.png"
    code, _, err = cli(["render", "--n", "2", "--size", "64x48", "--no-progress", *flags,
                        "--screenshot", str(still)], capsys)
    assert code == 0 and still.stat().st_size > 0, err


def test_a_huge_bad_value_is_shown_cut_short_in_its_one_line(tmp_path, capsys):
    path = tmp_path / "long.toml"
    path.write_text("[solver]\ndt = [" + ",".join(["1"] * 200_000) + "]\n")
    code, _, err = cli(["simulate", "--scene", str(path)], capsys)
    one_line(code, err, "solver.dt", "[1, 1, 1", "...")
    assert len(err) < 300, len(err)


@pytest.mark.parametrize("body, key", [
    ({"shape": "sphere", "radius": 1e300}, "radius"),          # its volume overflowed: a traceback
    ({"shape": "sphere", "radius": 1e-300}, "radius"),         # its volume was 0: NaN at t = 0
    ({"shape": "sphere", "radius": 1.0, "spacing": 1e-300}, "spacing"),
    ({"shape": "cube", "n": 3, "size": 1e300}, "size"),
    ({"shape": "box", "dims": [2, 2, 2], "size": [1.0, 1e-200, 1.0]}, "size"),
])
def test_lengths_whose_cube_leaves_float64_are_refused(body, key):
    with pytest.raises(SceneError, match=rf"bodies\[0\]\.{key}: must be .*between 1e-100 and 1e\+100 m"):
        scene_from_dict({"bodies": [body]})


def test_a_sphere_spacing_beyond_any_machine_is_refused_without_overflow():
    scene = scene_from_dict({"bodies": [{"shape": "sphere", "radius": 1e90, "spacing": 1e-90}]})
    with pytest.raises(SceneError, match=r"body\.spacing: .* makes about 4.19e\+300 particles"):
        preflight.check_scene(scene)
    fine = scene_from_dict({"bodies": [{"shape": "sphere", "radius": 1.0, "spacing": 1e-4}]})
    with pytest.raises(SceneError, match="of memory"):   # counted by formula, refused by memory
        preflight.check_memory(fine, available=10 ** 10)


def test_the_sphere_formula_count_is_close_to_the_lattice():
    spec = scene_from_dict({"bodies": [{"shape": "sphere", "radius": 1.0, "spacing": 0.01}]}).bodies[0]
    assert preflight._sphere_bound(spec) > preflight._COUNT_BY_FORMULA
    from softbody_app.core import bodies
    exact = len(bodies.sphere_lattice(1.0, 0.01))
    particles, _ = preflight.body_counts(spec)
    assert exact <= particles < 1.02 * exact    # errs on the side of refusing
