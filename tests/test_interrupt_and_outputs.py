"""Stopped runs keep readable outputs; failed runs leave what the user had untouched."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from softbody_app import fileio
from cli_helpers import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))




def start(*argv):
    """``python -m softbody_app ARGV`` in the background, stderr read line by line."""
    env = {**os.environ, "PYTHONPATH": ROOT, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "softbody_app", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")), daemon=True)
    reader.start()
    return proc, lines, reader


def wait_for(lines, text, proc, timeout=90.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(text in line for line in lines):
            return
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    raise AssertionError(f"never saw {text!r}: {''.join(lines)}")


def stop(proc, reader, sig):
    """Send ``sig``; the process must end within a second (plus writing its file)."""
    sent = time.monotonic()
    proc.send_signal(sig)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    seconds = time.monotonic() - sent
    reader.join(timeout=5)
    proc.stdout_text = proc.stdout.read()
    proc.stdout.close()
    proc.stderr.close()
    return seconds


def leftovers(folder):
    return [p.name for p in folder.iterdir() if fileio.TEMP_MARK in p.name]


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_simulate_keeps_its_frames_and_says_so(tmp_path, sig, code):
    out = tmp_path / "run.npz"
    # 1e12 s: an endless run, which says its estimate, shows progress and stops when told
    proc, lines, reader = start("simulate", "--preset", "plane", "--n", "4", "--duration", "1e12",
                                "--output", str(out), "--json", "--progress")
    wait_for(lines, "estimate:", proc)
    wait_for(lines, "steps  t=", proc)   # the progress bar: the loop is running
    time.sleep(0.5)
    seconds = stop(proc, reader, sig)
    err = "".join(lines)
    assert proc.returncode == code, err
    assert "Traceback" not in err and f"interrupted by {signal.Signals(sig).name}" in err
    assert seconds < 5.0
    bar = next(line for line in lines if "steps  t=" in line)
    assert "x real time" in bar and "left" in bar     # simulated time, real-time factor, time left
    summary = json.loads(proc.stdout_text.strip().splitlines()[-1])
    assert summary["interrupted"] is True and summary["diverged"] is False and summary["steps"] > 0
    data = np.load(out)
    t, x, v = data["t"], data["x"], data["v"]
    # frames every 1e10 steps: the initial state and the last one reached
    assert t[0] == 0.0 and t[-1] == pytest.approx(summary["sim_seconds"]) and len(t) == 2
    assert np.all(np.diff(t) > 0) and np.isfinite(x).all() and np.isfinite(v).all()
    assert x.shape == (len(t), 64, 3)
    assert leftovers(tmp_path) == []


def test_interrupted_render_closes_a_playable_video(tmp_path):
    import imageio.v3 as iio

    out = tmp_path / "drop.mp4"
    proc, lines, reader = start("render", "--preset", "plane", "--n", "4", "--size", "160x120",
                                "--duration", "100", "--output", str(out), "--progress")
    wait_for(lines, "frames  t=", proc)
    time.sleep(1.0)
    stop(proc, reader, signal.SIGINT)
    err = "".join(lines)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted by SIGINT" in err
    kept = int(err.split("wrote ")[1].split(" of ")[0])
    frames = iio.imread(out)   # every frame the file holds
    assert kept >= 1 and len(frames) == kept
    assert frames[0].shape == (120, 160, 3)
    assert leftovers(tmp_path) == []


def test_a_signal_during_set_up_exits_at_once_writing_nothing(tmp_path):
    out = tmp_path / "never.npz"
    proc, lines, reader = start("simulate", "--preset", "plane", "--n", "60", "--duration", "1",
                                "--output", str(out))
    wait_for(lines, "estimate:", proc)   # said before the model of 3.3 million springs is built
    stop(proc, reader, signal.SIGINT)
    err = "".join(lines)
    assert proc.returncode == 130 and "Traceback" not in err
    # stopped while building (nothing to keep) or in the loop (its frames so far, whole)
    if out.exists():
        assert np.isfinite(np.load(out)["x"]).all()
    assert leftovers(tmp_path) == []


# --- nothing the user has is lost ------------------------------------------------------
OLD = b"the user's old file\n"


@pytest.mark.parametrize("argv", [
    ["simulate", "--preset", "plane", "--n", "3", "--dt", "10"],               # bad input
    ["simulate", "--preset", "plane", "--n", "3", "--center", "0,-50,0"],       # starts in the plane
])
def test_an_existing_output_is_untouched_after_a_failed_run(tmp_path, capsys, argv):
    out = tmp_path / "keep.npz"
    out.write_bytes(OLD)
    before = out.stat()
    code, _, err = cli(argv + ["--output", str(out)], capsys)
    assert code == 2, err
    assert out.read_bytes() == OLD and out.stat().st_mtime_ns == before.st_mtime_ns
    assert leftovers(tmp_path) == []


def test_a_write_that_fails_half_way_leaves_the_old_file_whole(tmp_path, capsys, monkeypatch):
    out = tmp_path / "keep.npz"
    out.write_bytes(OLD)

    def half_then_full_disk(file, **arrays):
        file.write(b"PK\x03\x04 half a zip")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez_compressed", half_then_full_disk)
    code, _, err = cli(["simulate", "--preset", "plane", "--n", "3", "--duration", "0.01",
                        "--output", str(out)], capsys)
    assert code == 2 and err.count("\n") == 1 and str(out) in err, err
    assert "No space left on device" in err and "the file there before is untouched" in err
    assert out.read_bytes() == OLD
    assert leftovers(tmp_path) == []


def test_a_video_whose_encoder_fails_leaves_the_old_file_whole(tmp_path, capsys, monkeypatch):
    import pyvista

    out = tmp_path / "keep.mp4"
    out.write_bytes(OLD)
    calls = {"n": 0}
    original = pyvista.Plotter.write_frame

    def fail_on_third(self):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(28, "No space left on device")
        return original(self)

    monkeypatch.setattr(pyvista.Plotter, "write_frame", fail_on_third)
    code, _, err = cli(["render", "--preset", "plane", "--n", "3", "--size", "160x120", "--duration", "1",
                        "--output", str(out)], capsys)
    assert code == 2 and "Traceback" not in err, err
    assert [line for line in err.splitlines() if line.startswith("softbody")] == [
        f"softbody render: --output: writing {str(out)!r} failed: No space left on device; "
        "the file there before is untouched"]
    assert out.read_bytes() == OLD
    assert leftovers(tmp_path) == []


def test_a_diverged_run_replaces_the_file_whole_and_says_what_it_kept(tmp_path, capsys):
    out = tmp_path / "blowup.npz"
    out.write_bytes(OLD)
    code, _, err = cli(["simulate", "--preset", "plane", "--n", "4", "--dt", "0.004", "--duration", "1",
                        "--output", str(out)], capsys)
    assert code == 3 and err.count("\n") == 1
    frames = int(err.split("kept ")[1].split(" frames")[0])
    data = np.load(out)
    assert len(data["t"]) == frames and np.isfinite(data["x"]).all() and np.isfinite(data["v"]).all()
    assert f"up to t={data['t'][-1]:.4f} s" in err


def test_atomic_path_replaces_only_when_complete(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with fileio.atomic_path(target) as temp:
            open(temp, "w").write("half")
            raise RuntimeError("stopped")
    assert target.read_text() == "old" and leftovers(tmp_path) == []
    fileio.write_text_atomic(target, "new")
    assert target.read_text() == "new" and leftovers(tmp_path) == []
    mask = os.umask(0)
    os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~mask   # not mkstemp's private 0600


@pytest.mark.gui
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_closes_the_gui_cleanly(tmp_path, sig, code):
    out = tmp_path / "never.png"
    # a screenshot due only after 60 s: the window is up and playing when the signal comes
    proc, lines, reader = start("gui", "--preset", "plane", "--n", "4", "--screenshot", str(out),
                                "--quit-after", "60")
    said = []  # stdout: the screenshot mode says when its window is up
    threading.Thread(target=lambda: said.extend(iter(proc.stdout.readline, "")), daemon=True).start()
    wait_for(said, "window open, playing", proc, timeout=120)  # however slow the host
    time.sleep(1.0)  # a few frames: the signal comes in the middle of stepping and drawing
    assert proc.poll() is None, "".join(lines)
    seconds = stop(proc, reader, sig)
    err = "".join(lines)
    assert proc.returncode == code, err
    assert "Traceback" not in err and f"closed by {signal.Signals(sig).name}" in err
    assert seconds < 5.0
    assert not out.exists() and leftovers(tmp_path) == []


def test_interrupted_bench_exits_130_leaving_no_partial_report(tmp_path):
    out = tmp_path / "bench"
    proc, lines, reader = start("bench", "--only", "perf", "--quick", "--out", str(out))
    wait_for(lines, "timing every integrator", proc)
    time.sleep(1.0)
    seconds = stop(proc, reader, signal.SIGINT)
    err = "".join(lines)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert seconds < 5.0
    assert not (out / "perf.md").exists() and leftovers(out) == []
