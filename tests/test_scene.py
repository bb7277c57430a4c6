"""Scene validation for every key (in Python and through ``softbody simulate``), TOML round trip."""
from __future__ import annotations

import dataclasses
import math

import pytest

from softbody_app.cli.main import main
from softbody_app.core import (SceneError, Scene, load_preset, load_scene, preset_names, save_scene,
                               scene_from_dict, scene_to_dict, scene_to_toml)
from softbody_app.core import scene as scene_module

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

NUMBER_GT0 = "a number > 0"
NUMBER_GE0 = "a number >= 0"
VEC3 = "a list of 3 finite numbers"
TERRAINS = "plane, tilted-plane, sphere, bowl"
INTEGRATORS = "explicit-euler, midpoint, rk4, implicit-euler"

# (dotted key, bad value, words the message must contain besides the key)
BAD_VALUES = [
    ("title", 3, ["a string"]),
    ("body.n", 1, ["an integer >= 2"]),
    ("body.n", 0, ["an integer >= 2"]),
    ("body.n", 3.5, ["an integer >= 2"]),
    ("body.n", True, ["an integer >= 2"]),
    ("body.size", 0.0, [NUMBER_GT0, "m"]),
    ("body.size", -4.0, [NUMBER_GT0]),
    ("body.size", "4", [NUMBER_GT0]),
    ("body.size", math.inf, [NUMBER_GT0]),
    ("body.mass", 0.0, [NUMBER_GT0, "kg"]),
    ("body.mass", -1.0, [NUMBER_GT0]),
    ("body.mass", math.nan, [NUMBER_GT0]),
    ("body.center", [0.0, 9.0], [VEC3]),
    ("body.center", "origin", [VEC3]),
    ("body.center", [0.0, "9", 0.0], [VEC3]),
    ("body.center", [0.0, math.nan, 0.0], [VEC3]),
    ("body.rotation", "30", ["a number"]),
    ("body.rotation_axis", [0.0, 0.0, 0.0], ["non-zero"]),
    ("body.rotation_axis", [1.0, 0.0], [VEC3]),
    ("body.velocity", [1.0, 2.0, 3.0, 4.0], [VEC3]),
    ("body.angular_velocity", 5.0, [VEC3]),
    ("body.pinned", [0, -1], ["a list of particle indices"]),
    ("body.pinned", [1.5], ["a list of particle indices"]),
    ("body.pinned", [1000], ["particle indices must be < n^3 = 1000"]),
    ("springs.structural.stiffness", -1.0, [NUMBER_GE0, "N/m"]),
    ("springs.structural.damping", -60.0, [NUMBER_GE0, "N s/m"]),
    ("springs.shear.stiffness", -2000.0, [NUMBER_GE0]),
    ("springs.shear.damping", "60", [NUMBER_GE0]),
    ("springs.bending.stiffness", -0.5, [NUMBER_GE0]),
    ("springs.bending.damping", -1e-9, [NUMBER_GE0]),
    ("solver.integrator", "verlet", ["one of " + INTEGRATORS]),
    ("solver.integrator", 4, ["one of " + INTEGRATORS]),
    ("solver.dt", 0.0, [NUMBER_GT0, "s"]),
    ("solver.dt", -0.001, [NUMBER_GT0]),
    ("solver.duration", -1.0, [NUMBER_GE0]),
    ("solver.newton_tolerance", 0.0, [NUMBER_GT0]),
    ("solver.max_newton_iterations", 0, ["an integer >= 1"]),
    ("solver.max_newton_iterations", 2.5, ["an integer >= 1"]),
    ("solver.cg_tolerance", -1e-3, [NUMBER_GT0]),
    ("solver.linearized", "yes", ["true or false"]),
    ("solver.linearized", 1, ["true or false"]),
    ("solver.coarse_level", "always", ["one of auto, on, off"]),
    ("solver.rtol", 0.0, ["a number in [1e-14, 1]"]),
    ("solver.rtol", 1e-16, ["a number in [1e-14, 1]"]),
    ("solver.rtol", "tight", ["a number in [1e-14, 1]"]),
    ("solver.atol", -1e-6, ["a number > 0", "[atol_x m, atol_v m/s]"]),
    ("solver.atol", [1e-6], ["a pair [atol_x m, atol_v m/s]"]),
    ("solver.atol", [1e-6, 0.0], ["a pair [atol_x m, atol_v m/s]"]),
    ("solver.threads", 0, ["an integer in [1, "]),
    ("contact.restitution", -0.1, ["a number in [0, 1]"]),
    ("contact.restitution", 1.1, ["a number in [0, 1]"]),
    ("contact.friction", -0.3, [NUMBER_GE0]),
    ("contact.tolerance", 0.0, [NUMBER_GT0, "m"]),
    ("contact.restitution_threshold", -0.5, [NUMBER_GE0, "m/s"]),
    ("body_contact.restitution", 1.5, ["a number in [0, 1]"]),
    ("body_contact.friction", -1.0, [NUMBER_GE0]),
    ("body_contact.self_contact", "off", ["true or false"]),
    ("body_contact.self_contact", 0, ["true or false"]),
    ("world.gravity", [0.0, -9.8], [VEC3]),
    ("camera.position", [1.0, 2.0], [VEC3]),
    ("camera.focal_point", "centre", [VEC3]),
    ("camera.view_up", [0.0, 0.0, 0.0], ["non-zero"]),
]

# colliders: (list of tables, key in the message, words)
BAD_COLLIDERS = [
    ([{"type": "lava"}], "colliders[0].type", ["one of " + TERRAINS]),
    ([{"type": "plane"}, {"point": [0.0, 0.0, 0.0]}], "colliders[1].type", ["missing", TERRAINS]),
    ([{"type": "plane", "radius": 3.0}], "colliders[0].radius", ["not a key of a plane", "point, normal"]),
    ([{"type": "sphere", "normal": [0.0, 1.0, 0.0]}], "colliders[0].normal", ["center, radius"]),
    ([{"type": "sphere", "radius": -3.0}], "colliders[0].radius", [NUMBER_GT0]),
    ([{"type": "bowl", "radius": 0.0}], "colliders[0].radius", [NUMBER_GT0]),
    ([{"type": "bowl", "center": [2.0, 7.0]}], "colliders[0].center", [VEC3]),
    ([{"type": "plane", "point": "floor"}], "colliders[0].point", [VEC3]),
    ([{"type": "tilted-plane", "normal": [0.0, 0.0, 0.0]}], "colliders[0].normal", ["non-zero"]),
    (5, "colliders", ["a list of collider tables"]),
]


def _fields(cls, prefix=""):
    """Every leaf key of the scene schema, dotted (springs types expanded)."""
    out = []
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        if f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(f.default_factory):
            out += _fields(f.default_factory, key + ".")
        elif f.metadata.get("kind") == "bodies":  # the one-cube format's keys ([[bodies]]: test_bodies_scene)
            out += [f"body.{k}" for k in ("n", "size", "mass", "center", "rotation", "rotation_axis",
                                          "velocity", "angular_velocity", "pinned")]
            out += _fields(scene_module.Springs, "springs.")
        elif f.metadata.get("kind") != "colliders":
            out.append(key)
    return out


def test_bad_value_table_covers_every_validated_key():
    covered = {key for key, _, _ in BAD_VALUES}
    collider_keys = {c.split(".")[-1] for _, c, _ in BAD_COLLIDERS if "." in c}
    assert covered == set(_fields(Scene))
    assert collider_keys == {f.name for f in dataclasses.fields(scene_module.Collider)}


def with_value(data: dict, dotted: str, value) -> dict:
    *parents, leaf = dotted.split(".")
    target = data
    for key in parents:
        target = target.setdefault(key, {})
    target[leaf] = value
    return data


def assert_one_line_naming(message: str, key: str, words):
    assert "\n" not in message
    assert message.startswith(key + ":") or f" {key}:" in message, message
    for word in words:
        assert word in message, f"{word!r} not in {message!r}"


@pytest.mark.parametrize("key, value, words", BAD_VALUES, ids=[f"{k}={v!r}" for k, v, _ in BAD_VALUES])
def test_bad_value_is_rejected_naming_key_and_allowed_values(key, value, words):
    with pytest.raises(SceneError) as info:
        scene_from_dict(with_value({}, key, value))
    assert_one_line_naming(str(info.value), key, words)


@pytest.mark.parametrize("colliders, key, words", BAD_COLLIDERS, ids=[k for _, k, _ in BAD_COLLIDERS])
def test_bad_collider_is_rejected(colliders, key, words):
    with pytest.raises(SceneError) as info:
        scene_from_dict({"colliders": colliders})
    assert_one_line_naming(str(info.value), key, words)


@pytest.mark.parametrize("data, key, allowed", [
    ({"gravity": [0, -9.8, 0]}, "gravity", ["title", "body", "springs", "colliders", "solver", "contact", "world", "camera"]),
    ({"body": {"edge": 4.0}}, "body.edge", ["n", "size", "mass", "center", "rotation", "rotation_axis", "velocity", "angular_velocity"]),
    ({"springs": {"twist": {}}}, "springs.twist", ["structural", "shear", "bending"]),
    ({"springs": {"shear": {"k": 1.0}}}, "springs.shear.k", ["stiffness", "damping"]),
    ({"colliders": [{"type": "plane", "height": 1.0}]}, "colliders[0].height", ["type", "point", "normal", "center", "radius"]),
    ({"solver": {"method": "rk4"}}, "solver.method", ["integrator", "dt", "duration", "newton_tolerance"]),
    ({"contact": {"mu": 0.3}}, "contact.mu", ["restitution", "friction", "tolerance", "restitution_threshold"]),
    ({"world": {"g": 9.8}}, "world.g", ["gravity"]),
    ({"camera": {"fov": 30}}, "camera.fov", ["position", "focal_point", "view_up"]),
])
def test_unknown_keys_are_rejected_with_the_allowed_keys(data, key, allowed):
    with pytest.raises(SceneError) as info:
        scene_from_dict(data)
    assert_one_line_naming(str(info.value), key, ["unknown key"] + allowed)


@pytest.mark.parametrize("section", ["body", "springs", "solver", "contact", "world", "camera"])
def test_section_must_be_a_table(section):
    with pytest.raises(SceneError) as info:
        scene_from_dict({section: 3})
    assert_one_line_naming(str(info.value), section, ["must be a table"])


def test_boundary_values_are_accepted():
    scene = scene_from_dict({
        "body": {"n": 2, "rotation": -720.0},
        "springs": {"shear": {"stiffness": 0.0, "damping": 0.0}},
        "contact": {"restitution": 0.0, "friction": 0.0, "restitution_threshold": 0.0},
        "solver": {"duration": 0.0, "dt": 1e-6},
    })
    assert scene.body.n == 2 and scene.contact.restitution == 0.0 and scene.solver.duration == 0.0
    assert scene_from_dict({"contact": {"restitution": 1.0}}).contact.restitution == 1.0
    assert scene_from_dict({"body": {"n": 3}}).body.n == 3
    assert isinstance(scene_from_dict({"body": {"size": 4}}).body.size, float)   # ints are numbers
    assert scene_from_dict({"colliders": "bowl"}).terrain == "bowl"


def test_with_values_is_a_validated_copy():
    scene = load_preset("plane")
    faster = scene.with_values({"solver.dt": 0.002, "body.n": 5, "colliders": [{"type": "bowl"}]})
    assert (faster.solver.dt, faster.body.n, faster.terrain) == (0.002, 5, "bowl")
    assert (scene.solver.dt, scene.body.n, scene.terrain) == (0.001, 10, "plane")
    with pytest.raises(SceneError, match=r"^solver\.dt: must be a number > 0"):
        scene.with_values({"solver.dt": -1.0})


# --- TOML round trip ---------------------------------------------------------------------
def busy_scene():
    """A scene with every section away from its defaults."""
    return scene_from_dict({
        "title": 'A "quoted" title, with a back\\slash, a tab\tand ünïcode',
        "body": {"n": 7, "size": 2.5, "mass": 0.3, "center": [1.0, 2.5, -3.0], "rotation": 12.5,
                 "rotation_axis": [0.0, 1.0, 0.0], "velocity": [0.1, -2.0, 1e-7],
                 "angular_velocity": [0.0, 0.0, 3.14159]},
        "springs": {"structural": {"stiffness": 1e5, "damping": 0.0},
                    "shear": {"stiffness": 0.0, "damping": 0.0},
                    "bending": {"stiffness": 123.456, "damping": 7.0}},
        "colliders": [{"type": "sphere", "center": [0.5, -1.0, 0.0], "radius": 2.0},
                      {"type": "plane", "point": [0.0, -4.0, 0.0], "normal": [0.0, 2.0, 0.1]},
                      {"type": "bowl"}],
        "solver": {"integrator": "rk4", "dt": 1.0 / 60.0, "duration": 2.0, "newton_tolerance": 1e-6,
                   "max_newton_iterations": 3, "cg_tolerance": 1e-5, "linearized": True},
        "contact": {"restitution": 0.25, "friction": 1.5, "tolerance": 0.002, "restitution_threshold": 0.1},
        "world": {"gravity": [9.8 * 0.5, -9.8 * math.sqrt(3) / 2, 0.0]},
        "camera": {"position": [10.0, 5.0, 3.0], "view_up": [0.0, 1.0, 0.0]},
    })


@pytest.mark.parametrize("scene", [Scene(), busy_scene(), Scene().with_values({"colliders": []})]
                         + [load_preset(n) for n in ("plane", "tilted-plane", "sphere", "bowl", "free")],
                         ids=["default", "busy", "no-colliders", "plane", "tilted-plane", "sphere", "bowl", "free"])
def test_toml_round_trip_equals_the_scene(scene, tmp_path):
    text = scene_to_toml(scene)
    assert scene_from_dict(tomllib.loads(text)) == scene
    path = tmp_path / "scene.toml"
    save_scene(scene, path)
    assert load_scene(path) == scene
    assert scene_to_dict(load_scene(path)) == scene_to_dict(scene)


def test_toml_round_trip_of_a_title_with_a_newline():
    scene = Scene(title="two\nlines")
    assert scene_from_dict(tomllib.loads(scene_to_toml(scene))) == scene


def test_load_scene_errors_name_the_file(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(SceneError, match="nope.toml: cannot be read"):
        load_scene(missing)
    broken = tmp_path / "broken.toml"
    broken.write_text("[body\nn = 3\n")
    with pytest.raises(SceneError, match="broken.toml: not valid TOML") as info:
        load_scene(broken)
    assert "\n" not in str(info.value)
    bad = tmp_path / "bad.toml"
    bad.write_text("[body]\nn = 1\n")
    with pytest.raises(SceneError, match=r"^bad\.toml: body\.n: must be an integer >= 2"):
        load_scene(bad)


def test_unknown_preset_lists_the_presets():
    with pytest.raises(SceneError) as info:
        load_preset("moon")
    assert_one_line_naming(str(info.value), "preset", [", ".join(preset_names()), "'moon'"])


# --- the same bad input through ``softbody simulate`` ------------------------------------
def toml_text(data: dict) -> str:
    """Minimal TOML writer for test data (tables, arrays of tables, scalars, arrays)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float) and math.isnan(v):
            return "nan"
        if isinstance(v, float) and math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        return "[" + ", ".join(value(x) for x in v) + "]"

    lines, tables = [], []

    def emit(prefix, table):
        simple = {k: v for k, v in table.items() if not isinstance(v, dict)
                  and not (isinstance(v, list) and v and isinstance(v[0], dict))}
        if prefix:
            lines.append(f"[{prefix}]")
        lines.extend(f"{k} = {value(v)}" for k, v in simple.items())
        for k, v in table.items():
            if isinstance(v, dict):
                tables.append((f"{prefix}.{k}" if prefix else k, v))
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                for item in v:
                    lines.append(f"[[{k}]]")
                    lines.extend(f"{ik} = {value(iv)}" for ik, iv in item.items())

    emit("", data)
    while tables:
        emit(*tables.pop(0))
    return "\n".join(lines) + "\n"


CLI_CASES = ([(key, with_value({}, key, value), words) for key, value, words in BAD_VALUES]
             + [(key, {"colliders": c}, words) for c, key, words in BAD_COLLIDERS]
             + [("body.edge", {"body": {"edge": 4.0}}, ["unknown key"]),
                ("springs.shear.k", {"springs": {"shear": {"k": 1.0}}}, ["unknown key"]),
                ("gravity", {"gravity": [0.0, -9.8, 0.0]}, ["unknown key"])])


@pytest.mark.parametrize("key, data, words", CLI_CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(CLI_CASES)])
def test_bad_scene_file_through_cli_exits_2_with_one_line(key, data, words, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(toml_text(data))
    assert repr(tomllib.loads(path.read_text())) == repr(data)   # the file says what we mean
    code = main(["simulate", "--scene", str(path), "--duration", "0"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("softbody simulate: bad.toml: ")
    assert_one_line_naming(err.strip(), key, words)
