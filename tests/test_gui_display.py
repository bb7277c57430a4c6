"""``softbody gui`` with a DISPLAY / WAYLAND_DISPLAY that names no server: one line, exit 2."""
from __future__ import annotations

import os
import socket
import subprocess
import sys

import pytest

from softbody_app.cli.gui_command import unreachable_display, wayland_reachable, x11_reachable

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="X11 / Wayland sockets")


def free_display_number() -> int:
    for number in range(4711, 4811):
        name = f"/tmp/.X11-unix/X{number}"
        if not os.path.exists(name) and not x11_reachable(f":{number}"):
            return number
    pytest.skip("no free display number")


@linux_only
@pytest.mark.parametrize("variable", ["DISPLAY", "WAYLAND_DISPLAY"])
def test_gui_names_a_display_that_cannot_be_opened(tmp_path, variable):
    value = f":{free_display_number()}" if variable == "DISPLAY" else "wayland-nowhere"
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")}
    env.update({variable: value, "PYTHONPATH": ROOT, "XDG_RUNTIME_DIR": str(tmp_path)})
    proc = subprocess.run([sys.executable, "-m", "softbody_app", "gui", "--preset", "plane"],
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert f"cannot open the display {variable}={value!r}" in proc.stderr
    assert "xvfb-run -a" in proc.stderr and "QtAgg" not in proc.stderr


@linux_only
def test_a_listening_socket_counts_as_a_display(tmp_path):
    number = free_display_number()
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as server:
        server.bind(f"\0/tmp/.X11-unix/X{number}")  # abstract: no file to clean up
        server.listen(16)
        for display in (f":{number}", f":{number}.0", f"unix:{number}"):
            assert x11_reachable(display), display
            assert unreachable_display({"DISPLAY": display}) is None
    assert not x11_reachable(f":{number}")   # closed again
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as server:
        server.bind(str(tmp_path / "wayland-1"))
        server.listen(16)
        assert wayland_reachable("wayland-1", {"XDG_RUNTIME_DIR": str(tmp_path)})
        assert wayland_reachable(str(tmp_path / "wayland-1"), {})
        # one reachable display is enough, whichever the other names
        assert unreachable_display({"DISPLAY": ":x", "WAYLAND_DISPLAY": "wayland-1",
                                    "XDG_RUNTIME_DIR": str(tmp_path)}) is None
    assert not wayland_reachable("wayland-1", {"XDG_RUNTIME_DIR": str(tmp_path)})
    assert not wayland_reachable("wayland-1", {})   # relative, and no XDG_RUNTIME_DIR
    for bad in ("", "garbage", ":", ":x", "host:"):
        assert not x11_reachable(bad), bad
