"""``softbody gui`` on the command line: input errors (exit 2) and the screenshot mode."""
import os
import subprocess
import sys

import numpy as np
import pytest

from softbody_app.cli.main import main


@pytest.mark.parametrize("argv, flag", [
    (["--screenshot", "shot.jpg"], "--screenshot"),
    (["--screenshot", "/no/such/dir/shot.png"], "--screenshot"),
    (["--quit-after", "2"], "--quit-after"),
    (["--screenshot", "x.png", "--quit-after", "-1"], "--quit-after"),
    (["--n", "1"], "--n"),
    (["--preset", "moon"], "preset"),
])
def test_bad_input_is_one_line_naming_the_flag_and_exit_2(argv, flag, capsys):
    assert main(["gui", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("softbody gui: ") and flag in err and "\n" not in err


@pytest.mark.gui
def test_screenshot_mode_saves_the_whole_window_and_exits_0(tmp_path):
    from PIL import Image

    out = tmp_path / "window.png"
    result = subprocess.run(
        [sys.executable, "-m", "softbody_app", "gui", "--preset", "plane", "--n", "4",
         "--screenshot", str(out), "--quit-after", "0.5"],
        capture_output=True, text=True, timeout=120, env=dict(os.environ))
    assert result.returncode == 0, result.stderr
    image = np.asarray(Image.open(out).convert("RGB")).astype(float)
    assert image.shape[0] >= 400 and image.shape[1] >= 600
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    jelly = (r > 60) & (r > g + 40) & (r > b + 40)
    # the 3D view is composited into the grab: the red cube is there, not a black rectangle
    assert jelly.mean() > 0.002
    assert (image.sum(axis=2) < 30).mean() < 0.05
