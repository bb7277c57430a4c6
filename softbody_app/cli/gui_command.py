"""``softbody gui``: the desktop app (PySide6 + pyvistaqt); Qt is imported only in ``run``."""
from __future__ import annotations

import os
import socket
import sys

from ..core.errors import SceneError
from ..fileio import writable_problem
from .failure import fail
from .scene_args import add_scene_arguments, preflight, scene_from_args

#: Qt platforms that show a window without X11 or Wayland ("offscreen" is not one: the VTK view
#: cannot get an OpenGL context there, measured: "QOpenGLWidget: Failed to create context")
DISPLAY_PLATFORMS = ("vnc", "eglfs", "linuxfb")


def display_problem(environ=None, platform: str | None = None) -> str | None:
    """Why Qt could not open a window here (no X11/Wayland display), or None."""
    environ = os.environ if environ is None else environ
    platform = sys.platform if platform is None else platform
    if not platform.startswith("linux"):
        return None
    qpa = environ.get("QT_QPA_PLATFORM", "").split(":")[0]
    if qpa in DISPLAY_PLATFORMS or environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"):
        return None
    return ("no display: DISPLAY and WAYLAND_DISPLAY are unset; run it under a virtual X display "
            "(xvfb-run -a softbody gui ...; QT_QPA_PLATFORM=offscreen cannot draw the 3D view), "
            "or use softbody render for videos and stills without a window")


#: seconds to wait for a display server that may be across a network (ssh -X forwarding)
CONNECT_TIMEOUT = 2.0
NO_DISPLAY_HELP = ("run it under a virtual X display (xvfb-run -a softbody gui ...), or use softbody "
                   "render for videos and stills without a window")


def _connects(family, address) -> bool:
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.settimeout(CONNECT_TIMEOUT)
        try:
            probe.connect(address)
        except (OSError, ValueError):  # ValueError: a NUL inside a path name
            return False
    return True


def x11_reachable(display: str) -> bool:
    """Whether an X server accepts connections at ``display`` ([HOST]:NUMBER[.SCREEN])."""
    host, colon, rest = display.rpartition(":")
    number = rest.split(".")[0]
    if not colon or not number.isdigit():
        return False
    if host.startswith("/"):  # a socket path (XQuartz's launchd form)
        return _connects(socket.AF_UNIX, host + ":" + number)
    if host in ("", "unix"):  # the local socket, abstract or in /tmp/.X11-unix (Xlib tries both)
        name = f"/tmp/.X11-unix/X{number}"
        return _connects(socket.AF_UNIX, "\0" + name) or _connects(socket.AF_UNIX, name)
    return _connects(socket.AF_INET, (host, 6000 + int(number)))


def wayland_reachable(name: str, environ) -> bool:
    """Whether a Wayland compositor listens at ``name`` (a path, or relative to XDG_RUNTIME_DIR)."""
    runtime = environ.get("XDG_RUNTIME_DIR", "")
    if not os.path.isabs(name) and not runtime:
        return False
    return _connects(socket.AF_UNIX, os.path.join(runtime, name))


def unreachable_display(environ=None) -> str | None:
    """Why the display that DISPLAY / WAYLAND_DISPLAY names cannot be opened, or None.

    Checked by connecting to the server's socket, because Qt would otherwise fail deep inside
    and matplotlib first, with a message about its QtAgg backend instead of the display.
    """
    environ = os.environ if environ is None else environ
    if environ.get("QT_QPA_PLATFORM", "").split(":")[0] in DISPLAY_PLATFORMS:
        return None
    named = []
    if environ.get("DISPLAY"):
        if x11_reachable(environ["DISPLAY"]):
            return None
        named.append(f"DISPLAY={environ['DISPLAY']!r} (no X server answers there)")
    if environ.get("WAYLAND_DISPLAY"):
        if wayland_reachable(environ["WAYLAND_DISPLAY"], environ):
            return None
        named.append(f"WAYLAND_DISPLAY={environ['WAYLAND_DISPLAY']!r} (no Wayland compositor answers there)")
    if not named:
        return None
    return f"cannot open the display {' or '.join(named)}; {NO_DISPLAY_HELP}"


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "gui", help="open the desktop app", description=(
            "Open the desktop app: live 3D view, panels for scene, solver, material and display, "
            "energy plot. Keys: Space play/pause, S or Right step, R reset, C camera."))
    add_scene_arguments(parser)
    shot = parser.add_argument_group("screenshot (for docs and smoke checks)")
    shot.add_argument("--screenshot", metavar="FILE.png",
                      help="play, save a screenshot of the whole window after --quit-after s, exit")
    shot.add_argument("--quit-after", type=float, default=None, metavar="S",
                      help="seconds of wall time to run before the screenshot (default 2)")
    parser.set_defaults(run=run)
    return parser


def _fail(message: str, code: int = 2) -> int:
    return fail("gui", message, code)


def run(args) -> int:
    try:
        scene = scene_from_args(args)
    except SceneError as exc:
        return _fail(str(exc))
    if args.quit_after is not None and not (0.0 <= args.quit_after <= 3600.0):
        return _fail(f"--quit-after: must be a number of seconds in [0, 3600] (got {args.quit_after:g})")
    if args.quit_after is not None and args.screenshot is None:
        return _fail("--quit-after: only with --screenshot FILE.png")
    if args.screenshot is not None:
        problem = writable_problem("--screenshot", args.screenshot, (".png",))
        if problem:
            return _fail(problem)
    try:
        preflight("gui", scene)
    except SceneError as exc:
        return _fail(str(exc))
    problem = display_problem() or (sys.platform.startswith("linux") and unreachable_display())
    if problem:
        return _fail(problem)
    try:
        from ..gui.app import run_gui
    except ImportError as exc:  # a Qt or VTK library missing from the system
        return _fail(f"cannot start the desktop app: {exc}; see README.md (Install) for the system "
                     "libraries, or use softbody render")

    quit_after = 2.0 if args.quit_after is None else args.quit_after
    try:
        return run_gui(scene, screenshot=args.screenshot, quit_after=quit_after)
    except ImportError as exc:  # Qt, VTK or matplotlib's Qt backend cannot load here
        return _fail(f"cannot start the desktop app: {exc}; run it under xvfb-run -a, or use "
                     "softbody render")
