"""Interaction scripts: the GUI session records the hand, the file round-trips, a replay
reproduces the run bit for bit, and ``render --script`` reads them (bad ones exit 2)."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from core_helpers import resting_cube_scene
from softbody_app.core import SceneError, Simulation
from softbody_app.core.interaction import InteractionScript, load_script
from softbody_app.gui.session import Session


def _hand_session():
    """A session where the hand grabs, drags at a velocity, pins, releases (paused frames)."""
    scene = resting_cube_scene(4, gap=0.01)
    session = Session(scene)
    session.realtime = False
    session.steps_per_frame = 20
    session.step_frame()
    x = session.state.x
    session.grab(60, x[60])
    session.step_frame()
    session.move_grab(x[60] + [0.0, 0.3, 0.0], velocity=[0.5, 1.0, 0.0], glide=0.01)
    session.step_frame()
    session.toggle_pin(3)
    session.step_frame()
    session.release(after=0.01)  # a throw's follow-through: lets go inside the next frame
    assert session.sim.grabbed is not None
    session.step_frame()
    assert session.sim.grabbed is None
    return scene, session


def test_session_records_the_hand_and_a_replay_reproduces_it_bit_for_bit(tmp_path):
    scene, session = _hand_session()
    script = session.interaction_script()
    assert [e.action for e in script.events] == ["grab", "drag", "pin", "release"]
    assert session.scene.body.pinned == (3,)  # pins are scene data
    path = tmp_path / "hand.toml"
    script.save(path)
    loaded = load_script(path, 64)
    assert loaded.events == script.events  # floats survive the file exactly

    replay = Simulation.from_scene(scene)
    replay.play(loaded)
    replay.step(session.sim.steps)
    assert np.array_equal(replay.state.x, session.state.x)
    assert np.array_equal(replay.state.v, session.state.v)
    assert replay.pinned == [3] and replay.grabbed is None


def test_live_material_change_in_the_session_keeps_t_and_state():
    session = Session(resting_cube_scene(4, gap=0.5))
    session.realtime = False
    session.step_frame()
    state = session.state
    sim = session.sim
    message = session.set_all_springs(stiffness=5000.0)
    assert "applied live" in message
    assert session.state is state and session.time == state.t > 0.0
    assert session.sim is sim  # the same run (a view built on it stays valid)
    assert set(session.sim.model.spring_stiffness) == {5000.0}
    assert session.material_changes == [state.t]
    session.change({"body.mass": 2.0, "contact.friction": 0.5})
    assert session.state is state and len(session.material_changes) == 2
    session.toggle_pin(63)
    session.change({"body.n": 3})  # the particles themselves: a new model at t = 0
    assert session.time == 0.0 and session.material_changes == []
    assert session.sim.pinned == [] and not session.scene.body.pinned  # other sites now


@pytest.mark.parametrize("text, message", [
    ('[[event]]\ntime = 0.1\naction = "lift"\n', r"event\[0\].action: must be one of grab, drag, release, pin, unpin"),
    ('[[event]]\ntime = 0.1\naction = "grab"\nparticle = 3\n', r"event\[0\].target: missing"),
    ('[[event]]\ntime = 0.1\naction = "pin"\nparticle = 64\n', r"event\[0\].particle: must be an integer in \[0, 63\]"),
    ('[[event]]\ntime = 0.2\naction = "release"\n[[event]]\ntime = 0.1\naction = "release"\n',
     "event\\[1\\].time: must not be before"),
    ('[[event]]\ntime = -1\naction = "release"\n', "event\\[0\\].time: must be a number >= 0"),
    ('[[event]]\ntime = 0.1\naction = "release"\nparticle = 2\n', "event\\[0\\].particle: not a key of a release event"),
])
def test_bad_scripts_name_the_event_and_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(SceneError, match=message):
        load_script(path, 64)


def test_render_script_replays_the_hand_offscreen(tmp_path):
    script = tmp_path / "drag.toml"
    script.write_text(
        '[[event]]\ntime = 0.05\naction = "grab"\nparticle = 60\ntarget = [2.0, 3.0, -2.0]\n'
        '[[event]]\ntime = 0.05\naction = "drag"\ntarget = [2.0, 3.0, -2.0]\nvelocity = [0.0, 4.0, 0.0]\n')
    out = tmp_path / "still.png"
    cmd = [sys.executable, "-m", "softbody_app", "render", "--n", "4", "--center", "0,1.01,0",
           "--rotation", "0", "--script", str(script), "--size", "160x90", "--screenshot", str(out),
           "--at", "0.3"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert out.stat().st_size > 0
    bad = tmp_path / "bad.toml"
    bad.write_text('[[event]]\ntime = 0.1\naction = "pin"\nparticle = 99\n')
    done = subprocess.run(cmd[:-6] + ["--script", str(bad), "--size", "160x90", "--screenshot", str(out)],
                          capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1] == (
        "softbody render: --script: bad.toml: event[0].particle: must be an integer in [0, 63] (got 99)")


def test_script_text_round_trips():
    script = InteractionScript.from_dict({"event": [
        {"time": 0.0, "action": "grab", "particle": 1, "target": [0.1, 0.2, 0.3], "stiffness": 100.0},
        {"time": 0.5, "action": "drag", "target": [1, 2, 3]},
        {"time": 1.0, "action": "unpin", "particle": 1}]})
    import tomllib

    assert InteractionScript.from_dict(tomllib.loads(script.to_toml())).events == script.events
    assert script.duration == 1.0
