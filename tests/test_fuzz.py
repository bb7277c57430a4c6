"""Fuzz: generated scene files and flag values, valid and invalid, through the CLI and the library.

Every case must end in exit 0, 2 or 3 (the library: a result or ``SceneError`` /
``SimulationDiverged``), never a traceback, never NaN in a saved file, never a hang.  Each
case is bounded: bodies of at most 4 particles a side (or so large they are refused before
building), at most a few hundred steps, and a Hypothesis deadline.  Each test prints how many
cases it ran.
"""
from __future__ import annotations

import json
import math
from collections import Counter
from datetime import timedelta

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from softbody_app.cli.main import main
from softbody_app.core import Simulation, SceneError, SimulationDiverged, scene_from_dict
from softbody_app.core import preflight

CASES = dict(deadline=timedelta(seconds=20), database=None,
             suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

# --- values: the right kind, the wrong kind, and the edges --------------------------------
junk = st.one_of(st.text(max_size=8), st.booleans(), st.lists(st.integers(-3, 3), max_size=4),
                 st.just(float("nan")), st.just(float("inf")), st.just(-1e300))
small_float = st.floats(-20, 20, allow_nan=False)
any_float = st.one_of(small_float, st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1.0, float("nan"),
                                                    float("inf"), -float("inf")]))
vector = st.one_of(st.lists(small_float, min_size=3, max_size=3),
                   st.lists(any_float, min_size=0, max_size=4), junk)
# sizes that run in milliseconds, or are refused by the memory check before any model
body_n = st.one_of(st.integers(-2, 4), st.sampled_from([10 ** 3, 10 ** 4, 10 ** 6]), junk)
duration = st.one_of(st.sampled_from([0.0, 0.004, 0.01, 0.03]), st.sampled_from([-1.0, float("nan")]), junk)
dt = st.one_of(st.sampled_from([1e-4, 0.001, 0.002, 0.003, 0.01, 1 / 60, 0.5, 10.0]),
               st.sampled_from([0.0, -0.001, float("inf")]), junk)

SCENE_KEYS = {
    ("body", "n"): body_n,
    ("body", "size"): st.one_of(st.floats(0.1, 10), any_float, junk),
    ("body", "mass"): st.one_of(st.floats(0.01, 10), any_float, junk),
    ("body", "center"): vector,
    ("body", "rotation"): st.one_of(small_float, junk),
    ("body", "rotation_axis"): vector,
    ("body", "velocity"): st.one_of(vector, st.just([2e3, 0.0, 0.0])),
    ("body", "angular_velocity"): vector,
    ("springs", "structural"): st.fixed_dictionaries({"stiffness": st.one_of(st.floats(0, 1e5), any_float)}),
    ("springs", "shear"): st.fixed_dictionaries({"damping": st.one_of(st.floats(0, 500), any_float)}),
    ("springs", "bending"): st.one_of(st.fixed_dictionaries({"stiffness": st.just(0.0), "damping": st.just(0.0)}),
                                      junk),
    ("solver", "integrator"): st.one_of(st.sampled_from(["explicit-euler", "midpoint", "rk4", "implicit-euler"]),
                                        st.text(max_size=6)),
    ("solver", "dt"): dt,
    ("solver", "duration"): duration,
    ("solver", "linearized"): st.one_of(st.booleans(), junk),
    ("solver", "coarse_level"): st.one_of(st.sampled_from(["auto", "on", "off"]), junk),
    ("solver", "threads"): st.one_of(st.integers(-1, 4), junk),
    ("contact", "restitution"): st.one_of(st.floats(0, 1), any_float),
    ("contact", "friction"): st.one_of(st.floats(0, 2), any_float),
    ("world", "gravity"): vector,
    ("camera", "position"): vector,
    ("nonsense", "key"): junk,
}
collider = st.one_of(st.sampled_from(["plane", "tilted-plane", "sphere", "bowl"]),
                     st.fixed_dictionaries({"type": st.sampled_from(["plane", "sphere", "bowl", "cone"])},
                                           optional={"radius": any_float, "center": vector,
                                                     "normal": vector, "point": vector}),
                     junk)


@st.composite
def scene_data(draw):
    """A scene as nested data: a small bounded base with some keys replaced."""
    data = {"body": {"n": 3}, "solver": {"duration": 0.01, "dt": 0.002}}
    for (table, key) in draw(st.lists(st.sampled_from(sorted(SCENE_KEYS)), max_size=5, unique=True)):
        data.setdefault(table, {})[key] = draw(SCENE_KEYS[(table, key)])
    if draw(st.booleans()):
        data["colliders"] = draw(st.lists(collider, max_size=2))
    return data


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return '"' + value.encode("unicode_escape").decode("ascii").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(value)


def toml_text(data) -> str:
    lines = []
    for key, value in data.items():
        if isinstance(value, dict):
            lines.append(f"[{key}]")
            lines += [f"{k} = {toml_value(v)}" for k, v in value.items()]
        else:
            lines.insert(0, f"{key} = {toml_value(value)}")
    return "\n".join(lines) + "\n"


scene_file = st.one_of(
    scene_data().map(lambda d: toml_text(d).encode("utf-8")),
    st.binary(max_size=200),                                        # not text at all
    st.text(max_size=80).map(lambda t: t.encode("utf-8")),          # text, hardly TOML
    st.sampled_from([b"[body]\nn = 3\n[solver]\nduration = 0.01\n\xff\xfe", b"[body\n", b"n = 3\nn = 4\n"]),
)

number_text = st.one_of(st.floats(0, 5, allow_nan=False).map(repr),
                        st.sampled_from(["0", "-1", "nan", "inf", "1e9", "0.002", "0.01", "abc", "", "1,2",
                                         "1e300", "1e-300", "5e-324"]),
                        st.floats(-5, 5, allow_nan=False).map(repr))
vector_text = st.one_of(st.lists(st.floats(-60, 60, allow_nan=False).map(lambda f: f"{f:g}"),
                                 min_size=3, max_size=3).map(",".join),
                        st.lists(st.floats(-60, 60, allow_nan=False).map(lambda f: f"{f:g}"),
                                 min_size=1, max_size=4).map(",".join),
                        st.sampled_from(["0,-50,0", "1e9,0,0", "nan,0,0", "0,0", "", "a,b,c",
                                         "1e-300,0,0", "1e300,0,0", "0,0,0"]))
FLAGS = {
    "--integrator": st.sampled_from(["explicit-euler", "midpoint", "rk4", "implicit-euler", "euler", ""]),
    # mostly values that run (explicit Euler diverges above ~2 ms, within 0.3 s), some that must not
    "--dt": st.sampled_from(["0.001", "0.002", "0.004", "0.006", "0.01", "0.0166667", "0.0166667", "0.004",
                             "3", "10", "1e9", "0", "-1", "nan", "x", "5e-324"]),
    "--duration": st.sampled_from(["0", "0.005", "0.02", "0.05", "0.3", "0.3", "0.3", "0.1",
                                   "-1", "nan", "inf", "1e-12", "x"]),
    "--n": st.sampled_from(["2", "3", "4", "2", "3", "4", "1", "0", "-3", "1000", "10000", "2.5", "x"]),
    "--center": vector_text,
    "--velocity": vector_text,
    "--angular-velocity": vector_text,
    "--gravity": vector_text,
    "--restitution": number_text,
    "--friction": number_text,
    "--spring-k": number_text,
    "--damper-k": number_text,
    "--mass": number_text,
    "--size": number_text,
    "--terrain": st.sampled_from(["none", "plane", "sphere,bowl", "tilted-plane", "lava", "", ","]),
    "--save-every": st.sampled_from(["1", "5", "0", "-2", "x"]),
    "--coarse-level": st.sampled_from(["auto", "on", "off", "maybe"]),
    "--rotation-axis": vector_text,
    "--preset": st.sampled_from(["plane", "bowl", "free", "sphere", "tilted-plane", "moon"]),
}


@st.composite
def simulate_argv(draw, folder):
    argv = ["simulate", "--json", "--no-progress"]
    chosen = draw(st.lists(st.sampled_from(sorted(FLAGS)), max_size=4, unique=True))
    # a base that runs and one that diverges (explicit Euler at 6 ms, three times its limit);
    # the default preset's cube is kept small: a case must stay quick
    base = draw(st.sampled_from([{"--n": "3", "--duration": "0.02"},
                                 {"--n": "4", "--duration": "0.3", "--dt": "0.006"}]))
    for flag, value in base.items():
        if flag not in chosen:
            argv += [flag, value]
    for flag in chosen:
        argv += [flag, draw(FLAGS[flag])]
    output = draw(st.sampled_from(["run.npz", "run.npz", "run.npz", "", "/proc/x.npz", "missing/x.npz",
                                   "run.txt", None, None]))
    if output is not None:
        argv += ["--output", str(folder / output) if output not in ("", "/proc/x.npz") else output]
    return argv


def check_outcome(code, err, folder):
    assert code in (0, 2, 3), (code, err)
    assert "Traceback" not in err, err
    if code == 2:
        assert err.count("\n") == 1, err       # one line naming the input
    for saved in folder.glob("*.npz"):
        data = np.load(saved)
        for name in ("t", "x", "v"):
            assert np.isfinite(data[name]).all(), (saved, name)
        saved.unlink()
    assert [p.name for p in folder.iterdir() if ".part" in p.name] == []


def run_main(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope="module", autouse=True)
def compiled_kernels():
    """Compile (or load) every integrator's kernels once, so no case pays it in its deadline."""
    from softbody_app.core import load_preset

    for name in ("explicit-euler", "midpoint", "rk4", "implicit-euler"):
        Simulation.from_scene(load_preset("plane").with_values(
            {"body.n": 2, "solver.integrator": name})).step(2)


def report(capsys, what, outcomes):
    count = sum(outcomes.values())
    tally = ", ".join(f"{key}: {outcomes[key]}" for key in sorted(outcomes, key=str))
    with capsys.disabled():
        print(f"\nfuzz: {count} {what} cases ran ({tally})")


def test_fuzz_simulate_flags(tmp_path, capsys):
    outcomes = Counter()

    @settings(max_examples=300, **CASES)
    @given(st.data())
    def case(data):
        argv = data.draw(simulate_argv(tmp_path))
        code, out, err = run_main(argv, capsys)
        outcomes[f"exit {code}"] += 1
        check_outcome(code, err, tmp_path)

    case()
    report(capsys, "simulate-flag", outcomes)
    assert sum(outcomes.values()) >= 100 and len(outcomes) >= 2   # valid and invalid cases both came up


def test_fuzz_scene_files(tmp_path, capsys):
    outcomes = Counter()
    path = tmp_path / "scene.toml"

    @settings(max_examples=300, **CASES)
    @given(scene_file, st.sampled_from(["simulate", "gui"]), st.booleans())
    def case(content, command, with_output):
        path.write_bytes(content)
        argv = [command, "--scene", str(path)]
        if command == "simulate":
            argv += ["--json", "--no-progress"] + (["--output", str(tmp_path / "s.npz")] if with_output else [])
        else:  # a good scene would open the window: an unwritable screenshot stops it right after the checks
            argv += ["--screenshot", "/proc/x.png"]
        code, out, err = run_main(argv, capsys)
        outcomes[f"exit {code}"] += 1
        check_outcome(code, err, tmp_path)
        if command == "gui":
            assert code == 2

    case()
    report(capsys, "scene-file", outcomes)
    assert sum(outcomes.values()) >= 100 and len(outcomes) >= 2   # valid and invalid cases both came up


def test_fuzz_library(capsys):
    """The library path: scene_from_dict, the preflight checks, then stepping."""
    outcomes = Counter()

    @settings(max_examples=300, **CASES)
    @given(scene_data())
    def case(data):
        try:
            scene = scene_from_dict(data)
            preflight.check_scene(scene)
        except SceneError as exc:
            outcomes["SceneError"] += 1
            assert "\n" not in str(exc) and ":" in str(exc)
            return
        sim = Simulation.from_scene(scene)
        try:
            sim.step(preflight.whole_steps(scene.solver.duration, scene.solver.dt)[0])
            outcomes["ran"] += 1
        except SimulationDiverged as exc:
            outcomes["SimulationDiverged"] += 1
            assert exc.time <= scene.solver.duration and "\n" not in str(exc)
        assert np.isfinite(sim.state.x).all() and np.isfinite(sim.state.v).all()
        assert sim.time <= scene.solver.duration + 1e-12

    case()
    report(capsys, "library", outcomes)
    assert sum(outcomes.values()) >= 100 and len(outcomes) >= 2   # valid and invalid cases both came up


RENDER_FLAGS = {
    "--fps": st.sampled_from(["10", "30", "0", "inf", "1e-9", "x", "1000"]),
    "--size": st.sampled_from(["64x48", "65x48", "8x8", "64x", "1e9x2", "x"]),
    "--camera-position": vector_text,
    "--camera-focal-point": vector_text,
    "--camera-view-up": vector_text,
    "--color": st.sampled_from(["none", "strain", "speed", "rainbow"]),
    "--color-range": st.sampled_from(["0,1", "1,0", "nan,1", "0,inf", "x"]),
    "--springs": st.sampled_from(["struct", "shear,bending", "", "ropes"]),
    "--dt": st.sampled_from(["0.002", "0.006", "10", "0"]),
    "--n": st.sampled_from(["2", "3", "1", "1000"]),
}


def test_fuzz_render(tmp_path, capsys):
    """Fewer cases: each opens an offscreen VTK window (about half a second)."""
    import imageio.v2 as imageio

    outcomes = Counter()

    @settings(max_examples=30, **CASES)
    @given(st.lists(st.sampled_from(sorted(RENDER_FLAGS)), max_size=3, unique=True), st.data())
    def case(chosen, data):
        argv = ["render", "--preset", "plane", "--no-progress", "--duration", "0.1"]
        if "--n" not in chosen:
            argv += ["--n", "2"]
        if "--size" not in chosen:
            argv += ["--size", "64x48"]
        for flag in chosen:
            argv += [flag, data.draw(RENDER_FLAGS[flag])]
        still = data.draw(st.booleans())
        target = tmp_path / ("still.png" if still else "video.mp4")
        argv += ["--screenshot", str(target)] if still else ["--output", str(target)]
        code, out, err = run_main(argv, capsys)
        outcomes[f"exit {code}"] += 1
        check_outcome(code, err, tmp_path)
        if target.exists():   # whatever was kept must be a whole, readable file
            with imageio.get_reader(target) as reader:
                image = reader.get_data(0)
            assert image.ndim == 3 and np.isfinite(np.asarray(image, float)).all()
            target.unlink()
        import pyvista

        pyvista.close_all()

    case()
    report(capsys, "render", outcomes)
    assert sum(outcomes.values()) >= 20 and len(outcomes) >= 2


# --- sweeps: --vary grids, and sweep.toml on --resume ---------------------------------------
# Every case ends in exit 0 or exit 2 with one line; a grid that is valid runs (its points run
# one after another in this process: the executor is not what is fuzzed), and a folder that
# is refused keeps no temporary file.
import re  # noqa: E402
import shutil  # noqa: E402

try:  # Python 3.11+
    import tomllib  # noqa: E402
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # noqa: E402

VARY_KEYS = ["dt", "friction", "restitution", "n", "spring-k", "damper-k", "center", "velocity",
             "gravity", "terrain", "integrator", "solver.dt", "bodies.0.n", "bodies.1.mass",
             "colliders[0].radius", "colliders[5].radius", "body.nonsense", "dt.x", "", "n=n"]
sweep_number = st.sampled_from(["-1", "0", "0.001", "0.002", "0.5", "1", "2", "3", "1e3", "nan",
                                "inf", "1e300", "x", ""])
vary_values = st.one_of(
    st.lists(sweep_number, min_size=1, max_size=3).map(",".join),
    st.tuples(sweep_number, sweep_number, st.sampled_from(["0", "1", "2", "3", "-1", "x", str(10 ** 6),
                                                           str(10 ** 12)]),
              st.booleans()).map(lambda t: f"{t[0]}:{t[1]}:{'log:' if t[3] else ''}{t[2]}"),
    st.lists(st.lists(sweep_number, min_size=2, max_size=4).map(",".join), min_size=1, max_size=2).map(";".join),
    st.sampled_from(["plane,none", "plane+bowl", "lava", "explicit-euler,rk4", "leapfrog", "true"]),
    st.text(max_size=10),
)


#: specs that make a valid grid on both presets, so that valid cases come up as often as bad ones
GOOD_VARIES = [("dt", "0.001,0.002"), ("friction", "0:1:3"), ("n", "2,3"), ("spring-k", "1e3:1e4:log:2"),
               ("terrain", "plane,none"), ("integrator", "explicit-euler,rk4"), ("bodies.0.n", "2,3"),
               ("restitution", "0,1"), ("velocity", "0,0,0;1,0,0")]


@pytest.fixture
def serial_points(monkeypatch):
    """Run a sweep's points one after another in this process."""
    from softbody_app.sweep import executors
    from softbody_app.sweep.point import run_point

    monkeypatch.setattr(executors, "run_processes", lambda tasks, workers=None: (run_point(t) for t in tasks))


def check_sweep_outcome(code, err, folder):
    assert code in (0, 2), (code, err)
    assert "Traceback" not in err, err
    if code == 2:
        assert err.count("\n") == 1, err
    if folder.is_dir():
        assert [p.name for p in folder.iterdir() if ".part" in p.name] == []


def test_fuzz_sweep_grids(tmp_path, capsys, serial_points):
    outcomes = Counter()
    count = iter(range(10 ** 6))

    @settings(max_examples=60, **CASES)
    @given(st.sampled_from(["plane", "two-cubes"]),
           st.lists(st.one_of(st.tuples(st.sampled_from(VARY_KEYS), vary_values), st.sampled_from(GOOD_VARIES)),
                    min_size=1, max_size=2))
    def case(preset, varies):
        out = tmp_path / f"sweep{next(count)}"
        argv = ["sweep", "--preset", preset, "--n", "2", "--duration", "0.01", "--dt", "0.002",
                "--no-progress", "--out", str(out)]
        for key, values in varies:
            argv += ["--vary", f"{key}={values}"]
        code, out_text, err = run_main(argv, capsys)
        outcomes[f"exit {code}"] += 1
        check_sweep_outcome(code, err, out)
        if code == 2:
            assert not out.exists()  # refused before the folder was made
        else:
            rows = (out / "runs.csv").read_text().splitlines()
            assert len(rows) == 1 + int(re.search(r"(\d+) points? \(", out_text).group(1))
            shutil.rmtree(out)

    case()
    report(capsys, "sweep-grid", outcomes)
    assert sum(outcomes.values()) >= 40 and len(outcomes) == 2


junk_value = st.one_of(junk, st.integers(-3, 10 ** 6), st.floats(allow_nan=True),
                       st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
                       st.lists(st.dictionaries(st.sampled_from(["name", "spec", "x"]), st.text(max_size=4),
                                                max_size=2), max_size=2))
SWEEP_TABLE_KEYS = ["command", "argv", "created", "points", "fingerprint", "vary", "executor",
                    "workers", "scheduler", "metric", "frobnicate"]
VARY_ITEM_KEYS = ["name", "keys", "spec", "values", "extra"]


@st.composite
def manifest_edit(draw, data):
    """sweep.toml's data with some keys changed, removed or added; or its text cut or spoilt."""
    data = json.loads(json.dumps(data))
    kind = draw(st.sampled_from(["sweep", "vary", "scene", "text", "table"]))
    if kind == "sweep":
        key = draw(st.sampled_from(SWEEP_TABLE_KEYS))
        if draw(st.booleans()):
            data["sweep"].pop(key, None)
        else:
            data["sweep"][key] = draw(st.one_of(junk_value, st.sampled_from(
                ["dask", "processes", "tcp://h:1", "::::", "steps", 1, 2, "1"])))
    elif kind == "vary":
        item = data["sweep"]["vary"][0]
        key = draw(st.sampled_from(VARY_ITEM_KEYS))
        item[key] = draw(st.one_of(junk_value, st.sampled_from(
            ["dt", "friction", ["solver.dt"], "0.001,0.002", "0.001", [0.001, 0.002], [0.002, 0.001]])))
    elif kind == "scene":
        (table_name, key) = draw(st.sampled_from(sorted(SCENE_KEYS)))
        data["scene"].setdefault(table_name, {})
        if isinstance(data["scene"][table_name], dict):
            data["scene"][table_name][key] = draw(SCENE_KEYS[(table_name, key)])
    elif kind == "table":
        data[draw(st.sampled_from(["extra", "sweep", "scene"]))] = draw(junk_value)
    text = toml_text(data)
    if kind == "text":
        cut = draw(st.integers(0, len(text)))
        text = text[:cut] + draw(st.sampled_from(["", "\x00", "[[", "\ufffd", "=", "\n[sweep]\n"]))
    return text.encode("utf-8") if draw(st.booleans()) or kind != "text" else text.encode("utf-16")


def test_fuzz_sweep_manifests(tmp_path, capsys, serial_points):
    """Resume a finished two-point sweep whose sweep.toml was edited: a valid edit resumes
    (nothing left to run, or the journal is refused as another grid's), any other is one line."""
    base = tmp_path / "base"
    assert main(["sweep", "--n", "2", "--duration", "0.01", "--dt", "0.002", "--no-progress",
                 "--vary", "dt=0.001,0.002", "--out", str(base)]) == 0
    capsys.readouterr()
    original = tomllib.loads((base / "sweep.toml").read_text())
    outcomes = Counter()
    count = iter(range(10 ** 6))

    @settings(max_examples=80, **CASES)
    @given(manifest_edit(original))
    def case(content):
        folder = tmp_path / f"resume{next(count)}"
        shutil.copytree(base, folder)
        (folder / "sweep.toml").write_bytes(content)
        before = (folder / "runs.jsonl").read_bytes()
        code, _out, err = run_main(["sweep", "--resume", str(folder), "--no-progress"], capsys)
        outcomes[f"exit {code}"] += 1
        check_sweep_outcome(code, err, folder)
        if code == 2:
            assert (folder / "runs.jsonl").read_bytes() == before  # a refused resume writes nothing
        shutil.rmtree(folder)

    case()
    report(capsys, "sweep-manifest", outcomes)
    assert sum(outcomes.values()) >= 50 and len(outcomes) == 2
