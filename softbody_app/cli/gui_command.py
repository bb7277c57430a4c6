"""``softbody gui``: the desktop app (PySide6 + pyvistaqt); Qt is imported only in ``run``."""
from __future__ import annotations

import os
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
    problem = display_problem()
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
