"""Outputs are whole or absent on an upper-case suffix and a full disk; a failed write exits 2.

The full disk is made two ways: a file-size limit (``RLIMIT_FSIZE``, inherited by ffmpeg) on the
command's process, which needs no privileges, and, where mounting is permitted, a small tmpfs.
"""
from __future__ import annotations

import contextlib
import os
import resource
import signal
import subprocess
import sys
import time

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softbody_app import complete_files, fileio
from cli_helpers import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OLD = b"the user's old file\n"

# argv (after "softbody"), the output's name, and a size limit (bytes) the new file exceeds
FULL_DISK_CASES = {
    "npz": (["simulate", "--preset", "plane", "--duration", "0.02", "--output"], "keep.npz", 64_000),
    "mp4": (["render", "--preset", "plane", "--size", "320x240", "--duration", "1", "--no-progress",
             "--output"], "keep.mp4", 12_000),
    "gif": (["render", "--preset", "plane", "--size", "320x240", "--duration", "0.3", "--no-progress",
             "--output"], "keep.gif", 12_000),
    "png": (["render", "--preset", "plane", "--size", "320x240", "--screenshot"], "keep.png", 6_000),
}


def softbody(argv, cwd, file_size_limit=None):
    """``python -m softbody_app ARGV`` in ``cwd``; with a limit, no file may grow past it."""
    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (file_size_limit, file_size_limit))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past it fails (EFBIG) instead

    env = {**os.environ, "PYTHONPATH": ROOT}
    return subprocess.run([sys.executable, "-m", "softbody_app", *argv], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300,
                          preexec_fn=limit if file_size_limit else None)


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(fileio.TEMP_PREFIX))


def assert_failed_cleanly(proc, folder, name, flag):
    err = proc.stderr
    assert proc.returncode == 2, err
    assert "Traceback" not in err and err.count("\n") == 1, err
    assert err.startswith(f"softbody {proc.args[3]}: {flag}: writing {name!r} failed: "), err
    assert err.rstrip().endswith("the file there before is untouched"), err
    assert "wrote" not in proc.stdout
    assert (folder / name).read_bytes() == OLD
    assert leftovers(folder) == []


@pytest.mark.parametrize("kind", sorted(FULL_DISK_CASES))
def test_a_full_disk_leaves_the_old_file_whole_and_exits_2(tmp_path, kind):
    argv, name, limit = FULL_DISK_CASES[kind]
    (tmp_path / name).write_bytes(OLD)
    proc = softbody(argv + [name], tmp_path, file_size_limit=limit)
    assert_failed_cleanly(proc, tmp_path, name, argv[-1])


@contextlib.contextmanager
def small_tmpfs(folder, size="200k"):
    folder.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                             capture_output=True)
    if mounted.returncode != 0:
        pytest.skip("mounting a tmpfs is not permitted here")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=False)


@pytest.mark.skipif(os.geteuid() != 0 or not sys.platform.startswith("linux"), reason="mount needs root")
def test_an_mp4_on_a_full_tmpfs_is_refused_not_reported_written(tmp_path):
    # ffmpeg itself sees ENOSPC here and says so only on its own stderr
    with small_tmpfs(tmp_path / "disk") as disk:
        (disk / "old.mp4").write_bytes(OLD)
        (disk / "filler").write_bytes(b"\0" * 150_000)
        proc = softbody(["render", "--preset", "plane", "--size", "320x240", "--duration", "3",
                         "--no-progress", "--output", "old.mp4"], disk)
        assert_failed_cleanly(proc, disk, "old.mp4", "--output")
        assert "the disk is full" in proc.stderr


def test_upper_case_suffixes_write_the_named_file_whole(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "O.NPZ").write_bytes(OLD)
    code, _, err = cli(["simulate", "--preset", "plane", "--n", "3", "--duration", "0.02",
                        "--output", "O.NPZ"], capsys)
    assert code == 0, err
    with np.load(tmp_path / "O.NPZ") as data:
        assert data["x"].shape == (21, 27, 3) and np.isfinite(data["x"]).all()
    for flag, name in (("--output", "V.GIF"), ("--output", "V.MP4"), ("--screenshot", "S.PNG")):
        code, _, err = cli(["render", "--preset", "plane", "--n", "3", "--size", "64x64", "--duration",
                            "0.1", "--no-progress", flag, name], capsys)
        assert code == 0 and err == "", err
        assert complete_files.incomplete(tmp_path / name, os.path.splitext(name)[1]) is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["O.NPZ", "S.PNG", "V.GIF", "V.MP4"]


# --- the completeness check itself ---------------------------------------------------------
def _whole_files(folder):
    """One real file of each checked format, written by the libraries the commands use."""
    import imageio.v2 as imageio
    from PIL import Image

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for _ in range(5)]
    paths = {}
    paths[".npz"] = folder / "a.npz"
    np.savez_compressed(paths[".npz"], x=rng.normal(size=(50, 3)))
    paths[".png"] = folder / "a.png"
    Image.fromarray(frames[0]).save(paths[".png"])
    paths[".gif"] = folder / "a.gif"
    imageio.mimsave(paths[".gif"], frames, duration=0.1)
    paths[".mp4"] = folder / "a.mp4"
    with imageio.get_writer(paths[".mp4"], fps=10, macro_block_size=1, ffmpeg_log_level="error") as writer:
        for frame in frames:
            writer.append_data(frame)
    return paths


def test_every_truncation_of_a_real_file_is_found_incomplete(tmp_path):
    for suffix, path in _whole_files(tmp_path).items():
        data = path.read_bytes()
        assert complete_files.incomplete(path, suffix.upper()) is None, suffix
        cut = tmp_path / f"cut{suffix}"
        lengths = sorted({0, 1, 8, len(data) // 3, len(data) // 2, len(data) - 13, len(data) - 1})
        for length in lengths:
            cut.write_bytes(data[:length])
            assert complete_files.incomplete(cut, suffix) is not None, (suffix, length, len(data))


def test_commit_refuses_an_incomplete_file_and_keeps_the_old_one(tmp_path):
    target = tmp_path / "keep.mp4"
    target.write_bytes(OLD)
    atomic = fileio.AtomicFile(target)
    with open(atomic.temp, "wb") as f:  # what ffmpeg leaves when it cannot write its trailer
        f.write(b"\x00\x00\x00\x20ftypisom" + b"\0" * 20 + b"\x00\x00\x00\x00mdat" + b"\1" * 500)
    with pytest.raises(fileio.IncompleteOutput, match="moov"):
        atomic.commit()
    assert target.read_bytes() == OLD and leftovers(tmp_path) == []


def test_an_io_error_found_while_working_is_one_line_naming_the_path_and_exit_2(capsys, monkeypatch):
    # any command: a file or folder that fails only after the checks (a disk gone read-only,
    # a cache folder removed) is an I/O failure, not a traceback and not exit 1
    from softbody_app.core import simulation

    def read_only(*args, **kwargs):
        raise PermissionError(13, "Permission denied", "/data/cache/kernels.bin")

    monkeypatch.setattr(simulation.Simulation, "from_scene", read_only)
    code, _, err = cli(["simulate", "--preset", "plane", "--n", "3", "--duration", "0.01"], capsys)
    assert code == 2
    assert err == "softbody simulate: cannot use '/data/cache/kernels.bin': Permission denied\n"


def test_save_scene_fails_without_touching_the_old_scene(tmp_path, monkeypatch):
    from softbody_app.core import load_preset, save_scene

    target = tmp_path / "scene.toml"
    target.write_bytes(OLD)

    write_text = type(target).write_text

    def full_disk_half_way(self, text, *args, **kwargs):
        write_text(self, text[:len(text) // 2], *args, **kwargs)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(type(target), "write_text", full_disk_half_way)
    with pytest.raises(OSError, match="No space"):
        save_scene(load_preset("plane"), target)
    assert target.read_bytes() == OLD and leftovers(tmp_path) == []


def children(pid: int) -> list:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(p) for p in f.read().split()]
    except OSError:
        return []


def cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline") as f:
            return f.read()
    except OSError:
        return ""


@pytest.mark.skipif(not os.path.exists(f"/proc/{os.getpid()}/task/{os.getpid()}/children"),
                    reason="needs Linux /proc children")
def test_an_encoder_that_dies_mid_video_is_one_line_and_the_old_file_stays(tmp_path):
    (tmp_path / "keep.mp4").write_bytes(OLD)
    env = {**os.environ, "PYTHONPATH": ROOT}
    proc = subprocess.Popen([sys.executable, "-m", "softbody_app", "render", "--preset", "plane", "--n", "3",
                             "--size", "64x64", "--duration", "1e4", "--no-progress", "--output", "keep.mp4"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        encoder = []
        while not encoder and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
            encoder = [c for c in children(proc.pid) if fileio.TEMP_MARK in cmdline(c)]  # not its probe
        assert encoder, "ffmpeg never started"
        os.kill(encoder[0], signal.SIGKILL)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 2, err
    last = err.splitlines()[-1]   # after the run's estimate
    assert "Traceback" not in err and last.startswith("softbody render: --output: writing 'keep.mp4' failed: ")
    assert last.endswith("the file there before is untouched") and "FFMPEG COMMAND" not in err
    assert (tmp_path / "keep.mp4").read_bytes() == OLD and leftovers(tmp_path) == []


# --- any writer, any failure point, any suffix case -------------------------------------------
def _npz_bytes() -> bytes:
    import io

    buffer = io.BytesIO()
    np.savez_compressed(buffer, x=np.arange(300.0).reshape(100, 3))
    return buffer.getvalue()


NPZ = _npz_bytes()
TOML = b'title = "new"\n' * 40


@settings(max_examples=150, deadline=None)
@given(suffix=st.sampled_from([".npz", ".NPZ", ".Npz", ".toml", ".TOML"]),
       cut=st.one_of(st.none(), st.floats(0.0, 1.0)), says_so=st.booleans())
def test_atomic_path_keeps_the_old_file_whatever_the_writer_does(suffix, cut, says_so):
    """A writer stops at a random point (raising, or returning as if done), or finishes."""
    import tempfile

    data = NPZ if suffix.lower() == ".npz" else TOML
    stop = None if cut is None else int(cut * (len(data) - 1))  # a proper prefix, possibly empty
    with tempfile.TemporaryDirectory() as folder:
        target = Path(folder) / f"out{suffix}"
        target.write_bytes(OLD)
        silent_truncation = stop is not None and not says_so
        try:
            with fileio.atomic_path(target) as temp, open(temp, "wb") as f:
                f.write(data if stop is None else data[:stop])
                if stop is not None and says_so:
                    raise OSError(28, "No space left on device")
        except OSError as exc:
            assert stop is not None
            assert isinstance(exc, fileio.IncompleteOutput) == silent_truncation
            assert target.read_bytes() == OLD
        else:
            # only a whole file, or one whose format has no end marker (TOML), is renamed
            assert stop is None or (silent_truncation and suffix.lower() == ".toml")
            assert target.read_bytes() == (data if stop is None else data[:stop])
        assert leftovers(Path(folder)) == [] and [p.name for p in Path(folder).iterdir()] == [target.name]


def test_no_video_encoder_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    import imageio_ffmpeg._io

    def no_ffmpeg():  # what imageio-ffmpeg raises where no ffmpeg binary is installed
        raise RuntimeError("No ffmpeg exe could be found. Install ffmpeg on your system, or set "
                           "the IMAGEIO_FFMPEG_EXE environment variable.")

    monkeypatch.setattr(imageio_ffmpeg._io, "get_ffmpeg_exe", no_ffmpeg)
    out = tmp_path / "keep.mp4"
    out.write_bytes(OLD)
    code, stdout, err = cli(["render", "--preset", "plane", "--n", "3", "--size", "64x64", "--duration",
                             "0.1", "--no-progress", "--output", str(out)], capsys)
    assert code == 2 and stdout == ""
    assert err == (f"softbody render: --output: writing {str(out)!r} failed: the video encoder could not "
                   "start: No ffmpeg exe could be found. Install ffmpeg on your system, or set the "
                   "IMAGEIO_FFMPEG_EXE environment variable; the file there before is untouched\n")
    assert out.read_bytes() == OLD and leftovers(tmp_path) == []


@pytest.mark.gui
def test_a_gui_screenshot_on_a_full_disk_is_one_line_and_exit_2(tmp_path):
    (tmp_path / "shot.png").write_bytes(OLD)
    proc = softbody(["gui", "--preset", "plane", "--n", "3", "--screenshot", "shot.png", "--quit-after", "0.2"],
                    tmp_path, file_size_limit=20_000)   # a window image is far larger
    assert_failed_cleanly(proc, tmp_path, "shot.png", "--screenshot")


def test_an_error_while_writing_the_temporary_names_the_destination(tmp_path, capsys, monkeypatch):
    # a bench report on a full disk: the one line names report.md, not a hidden temporary
    target = tmp_path / "report.md"
    with pytest.raises(OSError) as caught:
        with fileio.atomic_path(target) as temp:
            with open(temp, "w") as f:
                f.write("half")
            raise OSError(28, "No space left on device", temp)
    assert caught.value.filename == str(target) and leftovers(tmp_path) == []
    from softbody_app.cli.main import io_problem

    assert io_problem(caught.value) == f"cannot use {str(target)!r}: No space left on device"
