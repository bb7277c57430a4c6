"""Input files that are not what they claim (issue 29): scene TOML, interaction scripts and mesh
files that are binary, UTF-16, nested 300 000 deep, a FIFO, a device, a directory or too large.
Every loader reads through ``core.textfile``: one line naming the file and the problem, exit 2,
no hang and no memory blow-up."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from softbody_app.core.errors import SceneError
from softbody_app.core.interaction import load_script
from softbody_app.core.scene import load_scene
from softbody_app.core import textfile
from cli_helpers import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LOADERS = {"scene": load_scene, "script": load_script}
SCRIPT = '[[event]]\ntime = 0.0\naction = "release"\n'


def one_line(code, err, *words):
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for word in words:
        assert word in err, (word, err)


def run_cli(*argv, timeout=120):
    """``python -m softbody_app ARGV`` in a fresh process; a hang fails as TimeoutExpired."""
    result = subprocess.run([sys.executable, "-m", "softbody_app", *argv], capture_output=True, text=True,
                            env={**os.environ, "PYTHONPATH": ROOT}, timeout=timeout)
    return result.returncode, result.stdout, result.stderr


def deep_toml(depth: int) -> str:
    return "a = " + "[" * depth + "]" * depth + "\n"


@pytest.mark.parametrize("kind", ["scene", "script"])
@pytest.mark.parametrize("content, words", [
    (deep_toml(300_000), ["nested too deeply"]),
    ("b = " + "{c = " * 5000 + "1" + "}" * 5000 + "\n", ["nested too deeply"]),
    (SCRIPT.encode("utf-16"), ["not UTF-8", "0xff", "offset 0"]),
    (bytes(range(256)) * 4, ["not UTF-8"]),
    (b'title = "a"\n\x00\x00\x00', ["NUL byte"]),
])
def test_a_file_that_is_not_toml_text_is_one_scene_error_naming_it(tmp_path, kind, content, words):
    path = tmp_path / f"bad_{kind}.toml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(SceneError) as caught:
        LOADERS[kind](path)
    message = str(caught.value)
    assert "\n" not in message and str(path) in message, message
    for word in words:
        assert word in message, message


@pytest.mark.parametrize("kind", ["scene", "script"])
def test_a_directory_is_refused_as_a_directory(tmp_path, kind):
    with pytest.raises(SceneError, match="is a directory"):
        LOADERS[kind](tmp_path)


@pytest.mark.parametrize("kind", ["scene", "script"])
def test_a_device_is_refused_without_reading_it(kind):
    # /dev/zero never ends: read, it would fill memory; it must be refused before any read
    with pytest.raises(SceneError, match="not a regular file"):
        LOADERS[kind]("/dev/zero")


def test_a_file_over_the_cap_is_refused_naming_the_cap(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text("# padding\n" * 20)
    with pytest.raises(SceneError, match=r"too large.*at most 100 bytes"):
        textfile.read_toml(path, "scene file", 100)
    path.write_text("# padding\n" * 9)
    assert textfile.read_toml(path, "scene file", 100) == {}


def test_a_growing_file_is_read_no_further_than_the_cap(tmp_path, monkeypatch):
    """A file that grows after the size check (a log being written) stops at the cap."""
    path = tmp_path / "growing.toml"
    path.write_text("# x\n")
    real_fstat = os.fstat

    def small_fstat(fd):  # the size at the check; the file is larger by the time it is read
        info = real_fstat(fd)
        path.write_text("# x\n" * 1000)
        return info
    monkeypatch.setattr(textfile.os, "fstat", small_fstat)
    with pytest.raises(SceneError, match="more than 100 bytes is too large"):
        textfile.read_toml(path, "scene file", 100)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this platform")
@pytest.mark.parametrize("argv", [["simulate", "--scene", "{fifo}"],
                                  ["render", "--script", "{fifo}", "--screenshot", "{out}"],
                                  ["simulate", "--scene", "{mesh_scene}"]])
def test_a_fifo_does_not_hang_a_command(tmp_path, argv):
    fifo = tmp_path / "input.toml"
    os.mkfifo(fifo)
    mesh = tmp_path / "pipe.stl"
    os.mkfifo(mesh)
    scene = tmp_path / "mesh.toml"
    scene.write_text('[[bodies]]\nshape = "mesh"\nfile = "pipe.stl"\nspacing = 0.1\n')
    args = [a.format(fifo=fifo, out=tmp_path / "s.png", mesh_scene=scene) for a in argv]
    code, out, err = run_cli(*args, timeout=120)   # no writer ever opens the FIFO
    one_line(code, err, "not a regular file")
    assert not (tmp_path / "s.png").exists()


@pytest.mark.parametrize("name", ["folder.stl", "zero.stl"])
def test_a_mesh_path_that_is_no_regular_file_is_one_line(tmp_path, capsys, name):
    target = tmp_path / name
    if name == "folder.stl":
        target.mkdir()
        word = "is a directory"
    else:
        target.symlink_to("/dev/zero")
        word = "zero.stl"
    scene = tmp_path / "mesh.toml"
    scene.write_text(f'[[bodies]]\nshape = "mesh"\nfile = "{name}"\nspacing = 0.1\n')
    code, _, err = cli(["simulate", "--scene", str(scene), "--duration", "0.01"], capsys)
    one_line(code, err, word)


@pytest.mark.parametrize("suffix", ["stl", "ply", "obj"])
def test_a_junk_mesh_prints_only_the_one_line(tmp_path, suffix):
    """VTK's own reader errors (a dozen lines) are silenced: stderr is the one line."""
    junk = tmp_path / f"junk.{suffix}"
    junk.write_bytes(bytes((i * 37 + 11) % 256 for i in range(3000)))
    scene = tmp_path / "mesh.toml"
    scene.write_text(f'[[bodies]]\nshape = "mesh"\nfile = "junk.{suffix}"\nspacing = 0.1\n')
    code, out, err = run_cli("simulate", "--scene", str(scene), "--duration", "0.01")
    one_line(code, err, f"junk.{suffix}", "cannot read it")


def test_a_bad_script_is_refused_before_the_model_is_built(tmp_path, capsys, monkeypatch):
    from softbody_app.core import simulation

    def no_model(*args, **kwargs):
        raise AssertionError("the model was built before the script was read")
    monkeypatch.setattr(simulation.Simulation, "from_scene", classmethod(no_model))
    script = tmp_path / "bad.toml"
    script.write_bytes(SCRIPT.encode("utf-16"))
    code, _, err = cli(["render", "--n", "2", "--script", str(script), "--screenshot",
                        str(tmp_path / "s.png")], capsys)
    one_line(code, err, "--script", "not UTF-8")
    assert not (tmp_path / "s.png").exists()
