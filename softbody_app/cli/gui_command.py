"""``softbody gui``: the desktop app (PySide6 + pyvistaqt); Qt is imported only in ``run``."""
from __future__ import annotations

from pathlib import Path

from ..core.errors import SceneError
from .failure import fail
from .scene_args import add_scene_arguments, scene_from_args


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
        out = Path(args.screenshot)
        if out.suffix.lower() != ".png":
            return _fail(f"--screenshot: must be a path ending in .png (got {args.screenshot!r})")
        if not out.parent.exists():
            return _fail(f"--screenshot: directory {str(out.parent)!r} does not exist")
    from ..gui.app import run_gui

    quit_after = 2.0 if args.quit_after is None else args.quit_after
    return run_gui(scene, screenshot=args.screenshot, quit_after=quit_after)
