"""Fuzz: generated interaction scripts, valid and invalid, through the loader, ``Simulation.play``
and ``softbody render --script``.

Every case ends in success, one ``SceneError`` line (exit 2) or a diverged run (exit 3), never
another exception or a traceback.  Cases stay small: an n = 2 cube (8 particles), a few dozen
steps, and a Hypothesis deadline.  Each test prints how many cases it ran.
"""
from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softbody_app.core import SceneError, Simulation, SimulationDiverged, load_preset
from softbody_app.core.interaction import ACTIONS, load_script
from test_fuzz import CASES, check_outcome, compiled_kernels, report, run_main, toml_value  # noqa: F401

PARTICLES = 8   # the n = 2 cube
junk = st.one_of(st.text(max_size=6), st.booleans(), st.lists(st.integers(-3, 3), max_size=4),
                 st.just(float("nan")), st.just(float("inf")), st.just(-1e300), st.just({"a": 1}))
time = st.one_of(st.floats(0, 0.06, allow_nan=False), st.sampled_from([0.0, -0.01, 1e300]), junk)
particle = st.one_of(st.integers(0, PARTICLES - 1), st.sampled_from([-1, PARTICLES, 2 ** 62]),
                     st.floats(0, 7), junk)
vector = st.one_of(st.lists(st.floats(-5, 10, allow_nan=False), min_size=3, max_size=3),
                   st.sampled_from([[0.0, 1e300, 0.0], [0.0, 9.0], [float("nan"), 0.0, 0.0]]), junk)
stiffness = st.one_of(st.floats(1.0, 1e4), st.sampled_from([0.0, -5.0, 1e300]), junk)
FIELDS = {"particle": particle, "target": vector, "velocity": vector, "stiffness": stiffness}


good = {"time": st.floats(0, 0.06, allow_nan=False), "particle": st.integers(0, PARTICLES - 1),
        "target": st.lists(st.floats(-5, 10, allow_nan=False), min_size=3, max_size=3),
        "velocity": st.lists(st.floats(-5, 5, allow_nan=False), min_size=3, max_size=3),
        "stiffness": st.floats(1.0, 1e4)}
OPTIONAL = {"grab": ("stiffness",), "drag": ("velocity",)}


@st.composite
def event(draw):
    """An event table: four in five well formed (with its optional keys at times), the rest
    with a value of the wrong kind or range, a key missing or one extra."""
    action = draw(st.sampled_from(ACTIONS))
    needs = {"grab": ("particle", "target"), "drag": ("target",), "pin": ("particle",),
             "unpin": ("particle",)}.get(action, ())
    data = {"time": draw(good["time"]), "action": action}
    for key in needs + tuple(k for k in OPTIONAL.get(action, ()) if draw(st.booleans())):
        data[key] = draw(good[key])
    if draw(st.sampled_from([False, False, False, False, True])):
        key = draw(st.sampled_from(["time", "action"] + sorted(FIELDS) + ["colour"]))
        if key in data and draw(st.booleans()):
            del data[key]
        else:
            data[key] = draw({"time": time, "action": st.one_of(st.sampled_from(["", "push", "GRAB"]), junk),
                              **FIELDS}.get(key, junk))
    return data


def script_text(events, top=None) -> str:
    lines = [] if top is None else [f"{k} = {toml_value(v)}" for k, v in top.items()]
    for item in events:
        lines.append("[[event]]")
        lines += [f"{k} = {toml_value(v)}" for k, v in item.items()]
    return "\n".join(lines) + "\n"


def _when(item) -> float:
    value = item.get("time")
    return value if isinstance(value, float) and value == value else 0.0


ordered = st.lists(event(), max_size=5).map(lambda items: sorted(items, key=_when))
script_file = st.one_of(
    ordered.map(lambda items: script_text(items).encode()),
    ordered.map(lambda items: script_text(items).encode()),
    ordered.map(lambda items: script_text(items).encode()),
    ordered.map(lambda items: script_text(items).encode("utf-16")),     # UTF-16: not UTF-8
    st.lists(event(), max_size=4).map(lambda items: script_text(items).encode()),   # any order
    st.tuples(ordered, st.dictionaries(st.sampled_from(["title", "event", "x"]), junk, max_size=1))
      .map(lambda p: script_text(*p).encode()),
    st.binary(max_size=200),
    st.text(max_size=60).map(lambda t: t.encode()),
    st.integers(1, 300_000).map(lambda d: ("event = " + "[" * d + "]" * d + "\n").encode()),
    st.sampled_from([b"[[event]]\ntime = 0\n", b"event = 3\n", b"[event]\ntime = 0\naction = 'release'\n",
                     b"[[event]\n", b"\x00\x00\x00"]),
)


@pytest.fixture(scope="module")
def cube_scene():
    return load_preset("plane").with_values({"body.n": 2, "body.size": 1.0, "body.center": [0, 1.5, 0],
                                                "solver.dt": 0.002})


def test_fuzz_interaction_scripts_through_loader_and_play(tmp_path, capsys, cube_scene):
    outcomes = Counter()
    path = tmp_path / "script.toml"

    @settings(max_examples=300, **CASES)
    @given(script_file)
    def case(content):
        path.write_bytes(content)
        try:
            script = load_script(path, num_particles=PARTICLES)
        except SceneError as exc:
            outcomes["SceneError"] += 1
            assert "\n" not in str(exc) and "script.toml" in str(exc), str(exc)
            return
        sim = Simulation.from_scene(cube_scene)
        sim.play(script)
        try:
            sim.step(30)
            outcomes["ran"] += 1
        except SimulationDiverged as exc:
            outcomes["SimulationDiverged"] += 1
            assert "\n" not in str(exc)
        assert np.isfinite(sim.state.x).all() and set(sim.pinned) <= set(range(PARTICLES))

    case()
    report(capsys, "interaction-script", outcomes)
    assert sum(outcomes.values()) >= 100 and outcomes["SceneError"] and outcomes["ran"]


def test_fuzz_render_script(tmp_path, capsys):
    """Fewer cases: each good one opens an offscreen VTK window for a still."""
    import imageio.v2 as imageio
    import pyvista

    outcomes = Counter()
    path = tmp_path / "script.toml"
    still = tmp_path / "still.png"

    @settings(max_examples=25, **CASES)
    @given(script_file)
    def case(content):
        path.write_bytes(content)
        argv = ["render", "--preset", "plane", "--n", "2", "--cube-size", "1", "--center", "0,1.5,0",
                "--dt", "0.002", "--no-progress", "--size", "64x48", "--script", str(path),
                "--screenshot", str(still), "--at", "0.05"]
        code, out, err = run_main(argv, capsys)
        outcomes[f"exit {code}"] += 1
        check_outcome(code, err, tmp_path)
        if code == 2:
            assert "--script" in err or "script.toml" in err, err
        if still.exists():   # a still that was kept is a whole image
            assert code == 0 and imageio.imread(still).ndim == 3
            still.unlink()
        pyvista.close_all()

    case()
    report(capsys, "render --script", outcomes)
    assert sum(outcomes.values()) >= 20 and outcomes["exit 2"]
