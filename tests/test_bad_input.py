"""Issue 21's table, row by row: every careless input ends in one line naming it, exit 2,
before any work starts (or, where the input is fine, in the run it asked for)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from softbody_app.cli.gui_command import display_problem
from softbody_app.core import Simulation, SimulationDiverged, load_preset, build_model
from softbody_app.core.errors import SceneError
from softbody_app.core import preflight
from cli_helpers import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = ["--preset", "plane", "--n", "3"]




def one_line_error(code, err, *words):
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for word in words:
        assert word in err, (word, err)


def run_cli(*argv, env=None, timeout=120):
    """``python -m softbody_app ARGV`` in a fresh process: (exit code, stdout, stderr, seconds)."""
    full_env = {**os.environ, "PYTHONPATH": ROOT, **(env or {})}
    start = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", "softbody_app", *argv], capture_output=True,
                            text=True, env=full_env, timeout=timeout)
    return result.returncode, result.stdout, result.stderr, time.perf_counter() - start


# --- scene files that are not text -------------------------------------------------------
@pytest.mark.parametrize("command", ["simulate", "gui"])
def test_binary_scene_file_is_one_line_naming_the_file(tmp_path, capsys, command):
    scene = tmp_path / "program.toml"
    scene.write_bytes(open(sys.executable, "rb").read(2000))  # the first 2000 bytes of a program
    code, _, err = cli([command, "--scene", str(scene)], capsys)
    one_line_error(code, err, str(scene), "not UTF-8", "TOML")


def test_scene_file_with_n_10000_is_refused_naming_the_largest_n_that_fits(tmp_path, capsys):
    scene = tmp_path / "huge.toml"
    scene.write_text("[body]\nn = 10000\n")
    code, _, err = cli(["simulate", "--scene", str(scene)], capsys)
    one_line_error(code, err, "body.n", "10000", "largest n that fits")


# --- big input: estimated before a model is built ----------------------------------------
def test_simulate_n_1000_is_refused_within_5_s():
    code, out, err, seconds = run_cli("simulate", "--n", "1000", timeout=60)
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert "--n" in err and "largest n that fits" in err
    assert seconds < 5.0, seconds   # the machine was not grown to 24 GB first


def test_the_library_refuses_too_large_a_body_before_allocating():
    with pytest.raises(SceneError, match="largest n that fits"):
        Simulation.from_scene(load_preset("plane").with_values({"body.n": 10000}))


def test_largest_n_is_the_edge_of_what_fits():
    scene = load_preset("plane")
    available = 2 * 2 ** 30
    n = preflight.largest_n("explicit-euler", available, springs=scene.springs)
    assert preflight.memory_needed(n, "explicit-euler", springs=scene.springs) <= available
    assert preflight.memory_needed(n + 1, "explicit-euler", springs=scene.springs) > available
    preflight.check_memory(scene.with_values({"body.n": n}), available=available)
    with pytest.raises(SceneError, match=f"largest n that fits is {n}"):
        preflight.check_memory(scene.with_values({"body.n": n + 1}), available=available)


def test_spring_count_formula_matches_the_built_lattice():
    for n in (2, 3, 5, 10):
        scene = load_preset("plane").with_values({"body.n": n})
        assert preflight.spring_count(n, scene.springs) == build_model(scene).num_springs
    no_bending = load_preset("plane").with_values({"body.n": 6, "springs.bending.stiffness": 0.0,
                                                   "springs.bending.damping": 0.0})
    assert preflight.spring_count(6, no_bending.springs) == build_model(no_bending).num_springs


@pytest.mark.parametrize("integrator, dt, steps", [("explicit-euler", 0.001, 100),
                                                   ("implicit-euler", 1 / 60, 6)])
def test_memory_estimate_bounds_the_measured_peak(integrator, dt, steps):
    """The estimate must not undercount: n = 30 landing on the plane, measured in its own process."""
    values = {"body.n": 30, "body.rotation": 0.0, "body.center": [0, 1.05, 0],
              "solver.integrator": integrator, "solver.dt": dt}
    code = ("import resource, sys\n"
            "from softbody_app.core import Simulation, load_preset\n"
            "import softbody_app.core.implicit_euler\n"
            "base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
            f"sim = Simulation.from_scene(load_preset('plane').with_values({values!r}))\n"
            f"sim.step({steps})\n"
            "assert sim.max_penetration() >= 0 and sim.stats['steps'] > 0\n"
            "print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) * 1024)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                            env={**os.environ, "PYTHONPATH": ROOT})
    assert result.returncode == 0, result.stderr
    grown = int(result.stdout.strip().splitlines()[-1])
    needed = preflight.memory_needed(30, integrator) - preflight.BASE_BYTES
    assert grown <= needed, (grown, needed)


def test_a_long_run_says_its_estimate_first(capsys):
    from softbody_app.cli.scene_args import preflight as check

    scene = load_preset("plane").with_values({"body.n": 40, "solver.duration": 20.0})
    found = check("simulate", scene)
    err = capsys.readouterr().err
    assert found.seconds > preflight.LONG_RUN_SECONDS
    assert "estimate: 64000 particles, 971916 springs, 20000 steps" in err and "min" in err
    check("simulate", load_preset("plane"))  # the default 5 s run takes about a second: silent
    assert capsys.readouterr().err == ""


# --- output paths, checked before stepping -----------------------------------------------
@pytest.mark.parametrize("argv, flag", [
    (["simulate", *SMALL, "--output", "/proc/x.npz"], "--output"),
    (["simulate", *SMALL, "--output", ""], "--output"),
    (["render", *SMALL, "--output", "/proc/x.mp4"], "--output"),
    (["render", *SMALL, "--output", ""], "--output"),
    (["render", *SMALL, "--screenshot", "/proc/x.png"], "--screenshot"),
    (["gui", *SMALL, "--screenshot", "/proc/x.png"], "--screenshot"),
    (["bench", "--out", "/proc/x"], "--out"),
    (["bench", "--out", ""], "--out"),
])
def test_unwritable_or_empty_output_is_one_line_before_any_work(argv, flag, capsys):
    start = time.perf_counter()
    code, out, err = cli(argv, capsys)
    one_line_error(code, err, flag)
    assert time.perf_counter() - start < 30  # not after a simulation (bench runs for minutes)


def test_gui_without_a_display_is_one_line_with_the_hint():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")}
    env["PYTHONPATH"] = ROOT
    result = subprocess.run([sys.executable, "-m", "softbody_app", "gui"], capture_output=True, text=True,
                            env=env, timeout=60)
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "no display" in result.stderr and "xvfb-run" in result.stderr and "QT_QPA_PLATFORM" in result.stderr
    assert display_problem({"DISPLAY": ":99"}, "linux") is None
    assert display_problem({"QT_QPA_PLATFORM": "vnc"}, "linux") is None
    # offscreen Qt gives the VTK view no OpenGL context: still no display for the app
    assert display_problem({"QT_QPA_PLATFORM": "offscreen"}, "linux") is not None
    assert display_problem({}, "linux") is not None


# --- time steps and durations --------------------------------------------------------------
@pytest.mark.parametrize("argv", [
    ["simulate", *SMALL, "--dt", "10"],
    ["simulate", *SMALL, "--dt", "1e9", "--duration", "0.1"],
    ["render", *SMALL, "--dt", "10", "--output", "never.mp4"],
])
def test_dt_longer_than_the_duration_is_refused(argv, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = cli(argv, capsys)
    one_line_error(code, err, "--dt", "solver.duration")
    assert list(tmp_path.iterdir()) == []


def test_the_last_step_lands_on_the_duration_or_the_duration_is_shortened_and_said(capsys):
    code, out, err = cli(["simulate", *SMALL, "--integrator", "implicit-euler", "--dt", "3", "--duration", "5",
                          "--json"], capsys)
    summary = json.loads(out.strip().splitlines()[-1])
    assert code == 0, err
    assert summary["steps"] == 1 and summary["sim_seconds"] == pytest.approx(3.0)  # not 6 s, past 5
    assert "not a whole number" in err and "shortened to 1 step, t = 3 s" in err
    code, out, err = cli(["simulate", *SMALL, "--integrator", "implicit-euler", "--dt", "0.25", "--duration", "5",
                          "--json"], capsys)
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["steps"] == 20 and summary["sim_seconds"] == pytest.approx(5.0, abs=1e-12)
    assert "shortened" not in err
    # 1/60 s steps make 3 s exactly, though 3 / (1/60) is not exactly 180 in floating point
    assert preflight.whole_steps(3.0, 1 / 60) == (180, True)


# --- the start state ------------------------------------------------------------------------
def test_cube_starting_below_the_plane_names_the_collider_and_the_depth(capsys):
    # unrotated, centre at y = -50: the bottom face is at -52, the plane at y = -1
    for integrator in ("explicit-euler", "implicit-euler"):
        code, out, err = cli(["simulate", "--preset", "plane", "--rotation", "0", "--center", "0,-50,0",
                              "--integrator", integrator], capsys)
        one_line_error(code, err, "--center", "colliders[0] (plane)", "starts 51 m inside")


def test_cube_straddling_the_ball_is_caught_though_no_particle_is_inside(capsys):
    # a 2-particle-per-edge cube of 8 m around the ball of radius 3: every corner is outside it
    code, out, err = cli(["simulate", "--preset", "sphere", "--n", "2", "--size", "8", "--center", "0,-1,0",
                          "--rotation", "0"], capsys)
    one_line_error(code, err, "colliders[0] (sphere)", "starts 3 m inside")


def test_a_resting_start_on_the_plane_is_allowed(capsys):
    # bottom face exactly on the plane (y = -1): contact, not penetration
    code, out, err = cli(["simulate", "--preset", "plane", "--n", "3", "--rotation", "0", "--center", "0,1,0",
                          "--duration", "0.01"], capsys)
    assert code == 0, err


def test_start_faster_than_the_speed_limit_is_refused_and_the_library_says_no_dt_helps(capsys):
    code, out, err = cli(["simulate", *SMALL, "--velocity", "1e9,0,0"], capsys)
    one_line_error(code, err, "--velocity", "speed limit 1000 m/s")
    code, out, err = cli(["simulate", *SMALL, "--angular-velocity", "0,1e6,0"], capsys)
    one_line_error(code, err, "--angular-velocity", "speed limit")
    sim = Simulation.from_scene(load_preset("plane").with_values({"body.n": 3, "body.velocity": [1e9, 0, 0]}))
    with pytest.raises(SimulationDiverged) as info:
        sim.step()
    assert "no time step helps" in str(info.value) and "try dt" not in str(info.value)


# --- divergence advice ---------------------------------------------------------------------
def test_implicit_divergence_does_not_suggest_implicit_euler():
    # the library does not preflight: a start 50 m through the plane throws implicit Euler out
    scene = load_preset("plane").with_values({"body.n": 4, "body.center": [0.0, -50.0, 0.0],
                                              "solver.integrator": "implicit-euler", "solver.dt": 1 / 60})
    sim = Simulation.from_scene(scene)
    with pytest.raises(SimulationDiverged) as info:
        sim.advance(1.0)
    message = str(info.value)
    assert "implicit-euler integrator" not in message
    assert "dt" in message and "damp" in message


def test_explicit_divergence_suggests_a_dt_that_runs(capsys):
    code, out, err = cli(["simulate", "--preset", "plane", "--n", "4", "--dt", "0.004", "--duration", "1"],
                         capsys)
    assert code == 3 and "or the implicit-euler integrator" in err
    suggested = float(err.split("try dt=")[1].split(" ")[0])
    code, out, err = cli(["simulate", "--preset", "plane", "--n", "4", "--dt", str(suggested), "--duration", "1"],
                         capsys)
    assert code == 0, err


# --- the camera ----------------------------------------------------------------------------
@pytest.mark.parametrize("camera, flag", [
    (["--camera-position", "0,0,0", "--camera-focal-point", "0,0,0"], "--camera-position"),
    (["--camera-position", "0,20,0", "--camera-focal-point", "0,0,0", "--camera-view-up", "0,1,0"],
     "--camera-view-up"),
])
def test_degenerate_camera_is_refused_instead_of_a_blank_png(camera, flag, tmp_path, capsys):
    shot = tmp_path / "blank.png"
    code, out, err = cli(["render", *SMALL, *camera, "--screenshot", str(shot)], capsys)
    one_line_error(code, err, flag)
    assert not shot.exists()


# --- timing --------------------------------------------------------------------------------
def test_ms_per_step_leaves_out_the_first_step():
    code, out, err, _ = run_cli("simulate", *SMALL, "--duration", "0.05", "--json")
    summary = json.loads(out.strip().splitlines()[-1])
    assert code == 0, err
    assert summary["ms_per_step"] == pytest.approx(
        1e3 * (summary["wall_seconds"] - summary["first_step_seconds"]) / (summary["steps"] - 1))
    # a fresh process loads the compiled kernels in its first step: far slower than the rest
    assert summary["first_step_seconds"] * 1e3 > 5 * summary["ms_per_step"]


def test_too_many_stored_frames_names_save_every(capsys, tmp_path):
    code, out, err = cli(["simulate", *SMALL, "--duration", "1e9", "--save-every", "1",
                          "--output", str(tmp_path / "t.npz")], capsys)
    one_line_error(code, err, "--save-every", "frames of the trajectory")


# --- float64 edges the fuzz suite turned up ---------------------------------------------------
@pytest.mark.parametrize("argv, words", [
    (["--dt", "5e-324"], ["--dt", "t + dt would round back to t"]),            # was OverflowError
    (["--rotation-axis", "1e-300,0,0"], ["--rotation-axis", "length"]),        # was ValueError
    (["--rotation-axis", "1e300,0,0"], ["--rotation-axis", "length"]),         # was OverflowError
])
def test_float64_edges_are_one_line_errors(argv, words, capsys):
    code, out, err = cli(["simulate", *SMALL, "--duration", "0.01", *argv], capsys)
    one_line_error(code, err, *words)


def test_overflowing_springs_diverge_with_advice_not_an_arpack_traceback(capsys):
    code, out, err = cli(["simulate", *SMALL, "--duration", "0.01", "--spring-k", "1e300"], capsys)
    assert code == 3 and "Traceback" not in err and err.count("\n") == 1, err
    assert "simulation diverged" in err and "smaller" in err


@pytest.mark.parametrize("make", ["device", "large"])
def test_a_scene_that_is_not_a_small_text_file_is_refused_without_reading_it(make, tmp_path, capsys):
    if make == "device":
        path = "/dev/zero"   # read_text would never return
    else:
        path = tmp_path / "disk.img"
        with open(path, "wb") as f:
            f.truncate(64 * 2 ** 20)   # sparse: 64 MiB of zeros
    start = time.perf_counter()
    code, out, err = cli(["simulate", "--scene", str(path)], capsys)
    one_line_error(code, err, str(path), "scene file")
    assert time.perf_counter() - start < 10


@pytest.mark.parametrize("fps", ["inf", "1e-9", "0", "5000"])
def test_frame_rates_no_encoder_takes_are_refused(fps, capsys, tmp_path):
    code, out, err = cli(["render", *SMALL, "--fps", fps, "--output", str(tmp_path / "v.mp4")], capsys)
    one_line_error(code, err, "--fps", "[1, 1000]")


class _FailsAbove:
    """Implicit Euler that blows up where dt exceeds ``max_dt`` or the dampers are below ``min_damping``."""

    def __init__(self, model, max_dt, min_damping, **options):
        from softbody_app.core.implicit_euler import ImplicitEuler

        self.inner = ImplicitEuler(model, **options)
        self.model, self.max_dt, self.min_damping = model, max_dt, min_damping

    def step(self, state, dt):
        new = self.inner.step(state, dt)
        if dt > self.max_dt and float(self.model.spring_damping.max()) < self.min_damping:
            new.v[0] = np.nan
        return new


@pytest.mark.parametrize("max_dt, min_damping, expect", [
    (0.005, np.inf, "dt=0.00417 s gets through"),            # 1/60 s halved twice
    (0.0, 200.0, "dampers 4 times stronger (damper coefficient 240 N s/m"),
    (0.0, np.inf, "neither dt down to"),
])
def test_implicit_advice_names_what_it_tried_and_what_got_through(monkeypatch, max_dt, min_damping, expect):
    import softbody_app.core.simulation as simulation

    real = simulation.make_integrator

    def fake(name, model, **options):
        if name != "implicit-euler":
            return real(name, model, **options)
        return _FailsAbove(model, max_dt, min_damping, **options)

    monkeypatch.setattr(simulation, "make_integrator", fake)
    scene = load_preset("plane").with_values({"body.n": 3, "solver.integrator": "implicit-euler",
                                              "solver.dt": 1 / 60})
    sim = Simulation.from_scene(scene)
    with pytest.raises(SimulationDiverged) as info:
        sim.step()
    assert expect in str(info.value) and "implicit-euler integrator" not in str(info.value)
    if max_dt:   # the suggested dt is one the retry really took
        assert info.value.suggested_dt <= max_dt < 2 * info.value.suggested_dt


# --- the adaptive integrators' tolerances ----------------------------------------------------
@pytest.mark.parametrize("argv, words", [
    (["--rtol", "0"], ["--rtol", "solver.rtol", "[1e-14, 1]"]),
    (["--rtol", "1e-17"], ["--rtol", "solver.rtol", "[1e-14, 1]"]),
    (["--rtol", "tight"], ["--rtol", "must be a number"]),
    (["--atol=-1e-6"], ["--atol", "solver.atol", "> 0"]),
    (["--atol", "1e-6,0"], ["--atol", "solver.atol", "[atol_x m, atol_v m/s]"]),
    (["--atol", "1,2,3"], ["--atol", "AX,AV"]),
    (["--atol", "nan"], ["--atol", "solver.atol"]),
])
def test_bad_tolerances_are_one_line_errors(argv, words, capsys):
    code, out, err = cli(["simulate", *SMALL, "--integrator", "dopri5", "--duration", "0.01", *argv], capsys)
    one_line_error(code, err, *words)


def test_bad_tolerance_in_a_scene_file_names_the_key(tmp_path, capsys):
    scene = tmp_path / "loose.toml"
    scene.write_text('[solver]\nintegrator = "dopri5"\natol = [1e-6, "fast"]\n')
    code, out, err = cli(["simulate", "--scene", str(scene)], capsys)
    one_line_error(code, err, "solver.atol", "pair")


def test_a_tolerance_the_controller_cannot_meet_exits_3_with_advice(capsys, monkeypatch):
    from softbody_app.core import adaptive

    monkeypatch.setattr(adaptive, "MIN_STEP", 5e-3)  # a floor above the steps 1e-12 needs
    code, out, err = cli(["simulate", "--preset", "free", "--n", "3", "--integrator", "dopri5",
                          "--rtol", "1e-12", "--duration", "0.1", "--dt", "0.01"], capsys)
    assert code == 3 and err.count("\n") == 1 and "Traceback" not in err, err
    assert "below the 0.005 s floor" in err and "solver.rtol" in err and "implicit-euler" in err


def test_fixed_step_integrators_ignore_the_tolerances(capsys):
    plain = cli(["simulate", *SMALL, "--integrator", "rk4", "--duration", "0.05", "--json"], capsys)
    tight = cli(["simulate", *SMALL, "--integrator", "rk4", "--duration", "0.05", "--json",
                 "--rtol", "1e-3", "--atol", "1e-2,1e-1"], capsys)
    assert plain[0] == tight[0] == 0
    a, b = (json.loads(run[1].strip().splitlines()[-1]) for run in (plain, tight))
    assert a["energy"] == b["energy"] and "accepted_steps" not in b
