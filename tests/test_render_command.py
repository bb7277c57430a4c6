"""``softbody render``: videos of every preset, time decoupling, divergence, bad input (exit 2)."""
import re

import numpy as np
import pytest

pv = pytest.importorskip("pyvista")
iio = pytest.importorskip("imageio.v3")

from softbody_app.cli.main import main  # noqa: E402
from softbody_app.core import Simulation, load_preset  # noqa: E402
from softbody_app.render import SceneView, make_plotter  # noqa: E402
from softbody_app.render.recording import VideoRecorder  # noqa: E402


pytestmark = pytest.mark.usefixtures("close_plotters")  # tests/conftest.py

PRESETS = ["plane", "tilted-plane", "sphere", "bowl", "free"]
SMALL = ["--n", "4", "--size", "160x120"]


def exit_code(argv):
    """main()'s exit code, whether it returns it or argparse exits with it."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def red_rows(frame):
    """Mean image row of the jelly's red pixels (NaN if none)."""
    rgb = frame.astype(int)
    red = (rgb[..., 0] > 70) & (rgb[..., 0] - rgb[..., 1] > 50) & (rgb[..., 0] - rgb[..., 2] > 50)
    return np.nonzero(red)[0].mean() if red.any() else np.nan


@pytest.mark.parametrize("name", PRESETS)
def test_short_render_of_each_preset(tmp_path, capsys, name):
    out = tmp_path / f"{name}.mp4"
    code = main(["render", "--preset", name, *SMALL, "--duration", "0.4", "--fps", "30", "--output", str(out)])
    assert code == 0
    frames = iio.imread(out)
    assert frames.shape == (12, 120, 160, 3)             # 0.4 s at 30 fps
    # not blank: a real picture has contrast, and the jelly is in it
    assert all(f.std() > 10 for f in frames)
    assert all(np.isfinite(red_rows(f)) for f in frames)
    # the picture changes over time
    changes = [np.abs(b.astype(int) - a.astype(int)).mean() for a, b in zip(frames, frames[1:])]
    assert min(changes) > 0.05
    if name != "free":  # with gravity, the jelly's pixels move down the frame as it falls
        assert red_rows(frames[-1]) > red_rows(frames[0]) + 1.0
    summary = capsys.readouterr()
    dt = load_preset(name).solver.dt          # the last frame is the step nearest 11/30 s
    last = round(11 / 30 / dt) * dt           # 0.367 s at dt = 1 ms, 0.366 s at 2 ms
    assert re.fullmatch(rf"wrote 12 frames \(160x120, 30 fps, {last:.3f} s simulated\) to \S+ in [\d.]+ s wall\n",
                        summary.out)
    assert "12/12 frames" in summary.err               # the progress bar went to stderr


def test_gif_output(tmp_path):
    out = tmp_path / "bowl.gif"
    assert main(["render", "--preset", "bowl", *SMALL, "--duration", "0.2", "--fps", "20", "--output", str(out)]) == 0
    frames = iio.imread(out)
    assert frames.shape[:3] == (4, 120, 160)


def test_frame_times_track_simulated_time_when_1_over_fps_is_not_a_multiple_of_dt(tmp_path):
    """fps 7 with dt 1 ms: 1/7 s is 142.857 steps. Each frame lands on the step nearest i/7 s."""
    scene = load_preset("free").with_values({"body.n": 3, "solver.dt": 0.001})
    sim = Simulation.from_scene(scene)
    plotter = make_plotter((64, 48))
    view = SceneView(plotter, sim.model)
    times = []
    recorder = VideoRecorder(sim, view, plotter, tmp_path / "f.mp4", fps=7)
    recorder.record(15, progress=lambda done, total, t: times.append(t))
    plotter.close()
    expected = np.arange(15) / 7.0
    assert np.abs(np.array(times) - expected).max() <= 0.0005 + 1e-12   # within dt/2, no drift
    assert sim.steps == round(14 / 7.0 / 0.001) == 2000
    assert iio.imread(tmp_path / "f.mp4").shape[0] == 15


def test_screenshot_at_a_time(tmp_path, capsys):
    shot = tmp_path / "s.png"
    code = main(["render", "--preset", "plane", *SMALL, "--springs", "struct,shear,bending", "--particles",
                 "--color", "strain", "--screenshot", str(shot), "--at", "0.25"])
    assert code == 0
    image = iio.imread(shot)
    assert image.shape[:2] == (120, 160)
    assert "t=0.250 s" in capsys.readouterr().out


def test_divergence_keeps_a_playable_file(tmp_path, capsys):
    out = tmp_path / "d.mp4"
    # explicit Euler at 10 ms is far above its ~2 ms stability limit
    code = main(["render", "--preset", "plane", *SMALL, "--dt", "0.01", "--duration", "2", "--output", str(out)])
    assert code == 3
    err = capsys.readouterr().err
    assert "simulation diverged: explicit-euler with dt=0.01 s" in err
    written, total = map(int, re.search(r"wrote (\d+) of (\d+) frames", err).groups())
    assert total == 60 and 1 <= written < total
    assert iio.imread(out).shape[0] == written             # the file is complete up to there


BAD = [
    (["--color", "stress"], "--color"),
    (["--size", "1280by720"], "--size"),
    (["--size", "161x120"], "--size"),                     # H.264 needs even sizes
    (["--fps", "0"], "--fps"),
    (["--fps", "-30"], "--fps"),
    (["--springs", "struct,torsion"], "--springs"),
    (["--at", "1"], "--at"),                              # --at without --screenshot
    (["--screenshot", "{tmp}/s.png", "--at", "9"], "--at"),  # beyond the 5 s duration
    (["--screenshot", "{tmp}/s.jpg"], "--screenshot"),
    (["--output", "{tmp}/video.avi"], "--output"),
    (["--output", "{tmp}/missing/video.mp4"], "--output"),
    (["--output", "{tmp}/afile/video.mp4"], "--output"),   # parent is a file
    (["--dt", "-1"], "--dt"),
    (["--camera-view-up", "0,0,0"], "--camera-view-up"),
    (["--color", "strain", "--color-range", "0.1,0.05"], "--color-range"),
    (["--color-range", "0,0.05"], "--color-range"),              # without a colour mode
]


@pytest.mark.parametrize("flags, flag", BAD)
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, flags, flag):
    (tmp_path / "afile").write_text("")
    flags = [f.replace("{tmp}", str(tmp_path)) for f in flags]
    assert exit_code(["render", "--preset", "plane", *flags]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("softbody render:") and flag in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]     # nothing was written


def test_unknown_colour_lists_the_allowed_modes(capsys):
    assert exit_code(["render", "--color", "stress"]) == 2
    assert "choose from 'none', 'strain', 'speed'" in capsys.readouterr().err


def test_renders_without_a_display_and_without_qt(tmp_path):
    """A headless machine: no DISPLAY, so VTK must fall back to EGL; Qt is never imported."""
    import os
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from softbody_app.cli.main import main\n"
        f"rc = main(['render', '--preset', 'sphere', '--n', '3', '--size', '96x64', '--at', '0.1', "
        f"'--screenshot', {str(tmp_path / 's.png')!r}])\n"
        "qt = sorted(m for m in sys.modules if m.split('.')[0] in ('PySide6', 'PyQt5', 'PyQt6', 'pyvistaqt'))\n"
        "print(rc, qt)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-1] == "0 []"
    image = iio.imread(tmp_path / "s.png")
    assert image.shape[:2] == (64, 96) and image.std() > 10
