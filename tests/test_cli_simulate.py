"""``softbody simulate``: trajectory file, JSON summary, flags override the scene, exit codes."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from softbody_app.core import Simulation, build_model, load_preset, preset_names
from cli_helpers import cli




def last_json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


SMALL = ["simulate", "--preset", "plane", "--n", "3", "--dt", "0.001", "--duration", "0.05"]


def test_output_holds_initial_every_kth_and_final_state(tmp_path, capsys):
    path = tmp_path / "run.npz"
    code, out, err = cli(SMALL + ["--save-every", "7", "--output", str(path), "--json"], capsys)
    assert code == 0, err
    data = np.load(path)
    t, x, v = data["t"], data["x"], data["v"]
    # 50 steps, every 7th: steps 0, 7, 14, ..., 49 and the final step 50
    expected_steps = list(range(0, 50, 7)) + [50]
    assert len(t) == len(expected_steps) == 9
    assert np.allclose(t, np.array(expected_steps) * 0.001, atol=1e-12)
    assert x.shape == v.shape == (9, 27, 3)
    scene = load_preset("plane").with_values({"body.n": 3, "solver.dt": 0.001})
    model = build_model(scene)
    assert np.array_equal(x[0], model.rest_positions) and np.array_equal(v[0], model.initial_velocities)
    # each frame is the state after that many steps
    sim = Simulation.from_scene(scene)
    for frame, steps in enumerate(expected_steps):
        sim.step(steps - sim.steps)
        assert np.allclose(x[frame], sim.state.x, atol=1e-12) and np.allclose(v[frame], sim.state.v, atol=1e-12)
    assert last_json(out)["steps"] == 50


def test_json_summary_values(capsys):
    code, out, err = cli(SMALL + ["--duration", "1.2", "--json"], capsys)   # lands on the plane at ~1.1 s
    assert code == 0, err
    summary = last_json(out)
    assert {"steps", "sim_seconds", "wall_seconds", "realtime_factor", "energy", "max_penetration",
            "diverged"} <= set(summary)
    assert set(summary["energy"]) == {"kinetic", "spring", "gravity", "total"}
    assert summary["steps"] == 1200
    assert summary["sim_seconds"] == pytest.approx(1.2)
    assert summary["wall_seconds"] > 0
    assert summary["realtime_factor"] == pytest.approx(summary["sim_seconds"] / summary["wall_seconds"], rel=1e-9)
    assert summary["diverged"] is False
    # the same run in Python gives the same final energies and penetration
    sim = Simulation.from_scene(load_preset("plane").with_values({"body.n": 3}))
    sim.step(1200)
    for key, value in sim.energies().items():
        assert summary["energy"][key] == pytest.approx(value, rel=1e-9, abs=1e-9)
    assert summary["max_penetration"] == pytest.approx(sim.max_penetration(), abs=1e-12)
    assert 0.0 <= summary["max_penetration"] <= 0.01
    assert summary["energy"]["total"] == pytest.approx(sum(summary["energy"][k] for k in ("kinetic", "spring", "gravity")))


def test_json_reports_the_substeps_of_steps_that_did_not_converge(capsys):
    """Implicit Euler at dt = 1 s: the landing's steps are taken in halved substeps, each
    split step still one step of dt in the summary; the cube ends on the plane."""
    code, out, err = cli(["simulate", "--preset", "plane", "--n", "4", "--integrator", "implicit-euler",
                          "--dt", "1", "--duration", "4", "--json"], capsys)
    assert code == 0, err
    summary = last_json(out)
    assert summary["steps"] == 4 and summary["sim_seconds"] == pytest.approx(4.0)
    assert 0 < summary["split_steps"] <= 4 and summary["substeps"] >= 2 * summary["split_steps"]
    assert summary["unconverged_steps"] >= summary["split_steps"]   # the solves not kept
    assert not summary["diverged"] and summary["max_penetration"] == 0.0
    assert summary["energy"]["kinetic"] < 1e-3


def test_without_json_prints_a_human_line(capsys):
    code, out, err = cli(SMALL, capsys)
    assert code == 0 and err == ""
    assert "50 steps" in out and "explicit-euler" in out


def test_divergence_exits_3_naming_the_suggested_dt(tmp_path, capsys):
    path = tmp_path / "blowup.npz"
    code, out, err = cli(["simulate", "--preset", "plane", "--dt", "0.004", "--duration", "1",
                          "--output", str(path), "--json"], capsys)
    assert code == 3
    assert err.count("\n") == 1 and "Traceback" not in err
    summary = last_json(out)
    assert summary["diverged"] is True
    suggested = summary["suggested_dt"]
    assert 0.0 < suggested < 2.0 / 976.0                      # inside explicit Euler's limit
    assert f"try dt={suggested:.3g} s" in err
    assert "explicit-euler" in err and "dt=0.004" in err
    data = np.load(path)                                      # the file ends at the last finite state
    assert data["t"][-1] == pytest.approx(summary["sim_seconds"])
    assert np.all(np.isfinite(data["x"]))
    # and the suggested dt runs
    code, out, err = cli(["simulate", "--preset", "plane", "--dt", f"{suggested:.3g}", "--duration", "1.5",
                          "--json"], capsys)
    assert code == 0, err
    assert last_json(out)["diverged"] is False


def test_flags_override_the_scene(tmp_path, capsys):
    path = tmp_path / "flags.npz"
    flags = ["--integrator", "rk4", "--dt", "0.002", "--duration", "0.1", "--n", "3", "--size", "2.0",
             "--mass", "2.0", "--spring-k", "500", "--damper-k", "3", "--gravity", "0,-1,0",
             "--center", "0,5,0", "--rotation", "10", "--rotation-axis", "0,1,0", "--velocity", "1,0,0",
             "--angular-velocity", "0,1,0", "--restitution", "0.5", "--friction", "0.1"]
    code, out, err = cli(["simulate", "--preset", "plane"] + flags + ["--output", str(path), "--json"], capsys)
    assert code == 0, err
    summary = last_json(out)
    assert summary["integrator"] == "rk4" and summary["dt"] == 0.002 and summary["steps"] == 50
    assert summary["particles"] == 27
    expected = load_preset("plane").with_values({
        "solver.integrator": "rk4", "solver.dt": 0.002, "body.n": 3, "body.size": 2.0, "body.mass": 2.0,
        **{f"springs.{t}.stiffness": 500.0 for t in ("structural", "shear", "bending")},
        **{f"springs.{t}.damping": 3.0 for t in ("structural", "shear", "bending")},
        "world.gravity": [0.0, -1.0, 0.0], "body.center": [0.0, 5.0, 0.0], "body.rotation": 10.0,
        "body.rotation_axis": [0.0, 1.0, 0.0], "body.velocity": [1.0, 0.0, 0.0],
        "body.angular_velocity": [0.0, 1.0, 0.0], "contact.restitution": 0.5, "contact.friction": 0.1})
    model = build_model(expected)
    data = np.load(path)
    assert np.allclose(data["x"][0], model.rest_positions) and np.allclose(data["v"][0], model.initial_velocities)
    sim = Simulation.from_scene(expected)
    sim.step(50)
    assert np.allclose(data["x"][-1], sim.state.x, atol=1e-12)
    assert summary["energy"]["gravity"] == pytest.approx(sim.energies()["gravity"], rel=1e-12)
    # mass 2 kg, g = 1 m/s^2 down: the energy accounts for both
    assert summary["energy"]["gravity"] == pytest.approx(np.sum(2.0 * 1.0 * sim.state.x[:, 1]), rel=1e-12)


def test_terrain_flag_replaces_the_colliders(capsys):
    code, out, err = cli(SMALL + ["--terrain", "none", "--duration", "1.5", "--json"], capsys)
    assert code == 0, err
    summary = last_json(out)
    # no plane: after 1.5 s of free fall from y = 9 the cube is far below y = -1
    gravity = summary["energy"]["gravity"]                     # sum m g y = 27 * 9.8 * y_com
    assert gravity / (27 * 9.8) == pytest.approx(9.0 - 0.5 * 9.8 * 1.5 ** 2 + 0.5 * 9.8 * 1.5 * 0.001, abs=1e-6)


@pytest.mark.parametrize("flags, names", [
    (["--dt", "-1"], ["--dt", "solver.dt", "> 0"]),
    (["--dt", "abc"], ["--dt", "must be a number", "'abc'"]),
    (["--n", "1"], ["--n", "body.n", ">= 2"]),
    (["--n", "2.5"], ["--n", "must be an integer"]),
    (["--size", "0"], ["--size", "> 0"]),
    (["--mass", "-1"], ["--mass", "> 0"]),
    (["--duration", "-1"], ["--duration", ">= 0"]),
    (["--integrator", "verlet"], ["--integrator", "explicit-euler, midpoint, rk4, implicit-euler"]),
    (["--restitution", "1.5"], ["--restitution", "[0, 1]"]),
    (["--friction", "-0.3"], ["--friction", ">= 0"]),
    (["--spring-k", "-5"], ["--spring-k", ">= 0"]),
    (["--damper-k", "-5"], ["--damper-k", ">= 0"]),
    (["--gravity", "1,2"], ["--gravity", "X,Y,Z"]),
    (["--center", "a,b,c"], ["--center", "X,Y,Z"]),
    (["--rotation-axis", "0,0,0"], ["--rotation-axis", "non-zero"]),
    (["--terrain", "lava"], ["--terrain", "plane, tilted-plane, sphere, bowl"]),
    (["--preset", "moon"], ["preset", ", ".join(preset_names())]),
    (["--save-every", "0"], ["--save-every", ">= 1"]),
    (["--output", "trajectory.txt"], ["--output", ".npz"]),
    (["--output", "/no/such/dir/run.npz"], ["--output", "does not exist"]),
    (["--scene", "/no/such/scene.toml"], ["scene.toml", "cannot be read"]),
    (["--preset", "plane", "--scene", "x.toml"], ["--scene", "not allowed with"]),
    (["--bogus", "1"], ["unrecognized arguments", "--bogus"]),
])
def test_bad_flags_exit_2_with_one_line(flags, names, capsys):
    code, out, err = cli(["simulate"] + flags, capsys)
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("softbody simulate: " if "--bogus" not in flags else "softbody: ")
    for name in names:
        assert name in err, err


def test_python_dash_m_entry_point(tmp_path):
    """One real process: ``python -m softbody_app simulate ... --json`` (costs the import time once)."""
    result = subprocess.run([sys.executable, "-m", "softbody_app", "simulate", "--preset", "free", "--n", "2",
                             "--duration", "0.02", "--json"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    summary = last_json(result.stdout)
    assert summary["steps"] == 10 and summary["integrator"] == "rk4" and summary["particles"] == 8
    # free preset: no gravity, no terrain, spinning: nothing to penetrate, energy all kinetic + spring
    assert summary["max_penetration"] == 0.0 and summary["energy"]["gravity"] == 0.0
    bad = subprocess.run([sys.executable, "-m", "softbody_app", "simulate", "--n", "1"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "Traceback" not in bad.stderr
