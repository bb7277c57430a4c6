"""``softbody render``: draw a scene offscreen to an MP4/GIF video or a PNG still (no X server needed).

The scene flags are those of ``softbody simulate``, except that ``--size`` here is the frame
size WxH in pixels; the cube's edge length is ``--cube-size``.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..core.errors import SceneError, SimulationDiverged
from .failure import fail
from .scene_args import parse_vector, add_scene_arguments, scene_from_args

COLOR_MODES = ("none", "strain", "speed")
#: videos up to this many pixels per frame (640x480) are anti-aliased; stills always are
SMOOTH_VIDEO_PIXELS = 640 * 480
#: --springs names -> spring types (the template's short name "struct" is accepted)
SPRING_NAMES = {"struct": "structural", "structural": "structural", "shear": "shear", "bending": "bending"}


def _frame_size(text):
    parts = text.lower().split("x")
    try:
        width, height = (int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be WIDTHxHEIGHT in pixels, e.g. 1280x720 (got {text!r})") from None
    if not (16 <= width <= 7680 and 16 <= height <= 4320):
        raise argparse.ArgumentTypeError(f"width and height must be 16..7680 x 16..4320 pixels (got {text!r})")
    return width, height


def _positive_number(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number > 0 (got {text!r})") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0 (got {text!r})")
    return value


def _seconds(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a time in s >= 0 (got {text!r})") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be a time in s >= 0 (got {text!r})")
    return value


def _color_range(text):
    parts = text.split(",")
    try:
        low, high = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be two numbers LOW,HIGH (got {text!r})") from None
    if not high > low:
        raise argparse.ArgumentTypeError(f"must have LOW < HIGH (got {text!r})")
    return low, high


def _spring_list(text):
    names = [t.strip() for t in text.split(",") if t.strip()]
    unknown = [t for t in names if t not in SPRING_NAMES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown spring type(s) {', '.join(unknown) or repr(text)}; "
                                         "allowed: struct (or structural), shear, bending")
    return frozenset(SPRING_NAMES[t] for t in names)


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "render", help="render a scene offscreen to an MP4/GIF video or a PNG still",
        description="Render a scene offscreen (no display needed) to an MP4 or GIF video, or a PNG "
                    "still with --screenshot. Scene flags are those of `softbody simulate`; --size is "
                    "the frame size here, the cube's edge length is --cube-size.",
        conflict_handler="resolve")  # lets our --size (pixels) replace the scene's --size (m)
    add_scene_arguments(parser)
    parser.add_argument("--cube-size", dest="size", type=float, default=None, metavar="SIZE",
                        help="cube edge length, m (the scene flag --size of `softbody simulate`)")
    out = parser.add_argument_group("video")
    out.add_argument("--fps", type=_positive_number, default=30.0, help="frames per simulated second (default 30)")
    out.add_argument("--size", dest="frame_size", type=_frame_size, default=(1280, 720), metavar="WxH",
                     help="frame size in pixels (default 1280x720; even numbers for MP4); stills and "
                          "videos up to 640x480 are anti-aliased (MSAA)")
    out.add_argument("--output", metavar="FILE", default=None,
                     help="video file, .mp4 (H.264) or .gif (default out.mp4)")
    out.add_argument("--springs", type=_spring_list, default=frozenset(), metavar="TYPES",
                     help="draw springs as lines: comma list of struct, shear, bending")
    out.add_argument("--particles", action="store_true", help="draw the particles as points")
    out.add_argument("--color", choices=COLOR_MODES, default="none",
                     help="colour the surface by per-particle strain |l-r|/r or speed |v| (default none)")
    out.add_argument("--color-range", type=_color_range, default=None, metavar="LOW,HIGH",
                     help="fixed colour scale of --color (default strain 0,0.15; speed 0 to the "
                          "free-fall speed from the start)")
    out.add_argument("--no-text", action="store_true", help="hide the integrator/dt/time overlay")
    view = parser.add_argument_group("camera (override the scene's [camera] table)")
    for name, text in (("position", "camera position X,Y,Z, m"), ("focal_point", "point looked at X,Y,Z, m"),
                       ("view_up", "up direction on screen X,Y,Z")):
        view.add_argument(f"--camera-{name.replace('_', '-')}", dest=f"camera_{name}", type=parse_vector,
                          default=None, metavar="X,Y,Z", help=text)
    out.add_argument("--screenshot", metavar="FILE.png", default=None,
                     help="write one PNG still at time --at instead of a video")
    out.add_argument("--at", type=_seconds, default=None, metavar="S",
                     help="simulated time of the --screenshot, s (default 0)")
    out.add_argument("--script", metavar="FILE.toml", default=None,
                     help="replay a timed list of grabs, drags, releases and pins (TOML [[event]] "
                          "tables: time, action, particle, target; File > Save interaction in the GUI)")
    parser.set_defaults(run=run)
    return parser


def _fail(message: str, code: int = 2) -> int:
    return fail("render", message, code)


def _check_writable(flag: str, path: Path, suffixes) -> str | None:
    """An error message if ``path`` cannot be written as one of ``suffixes``, else None."""
    if path.suffix.lower() not in suffixes:
        return f"{flag}: must be a file ending in {' or '.join(suffixes)} (got {str(path)!r})"
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        return f"{flag}: {str(path)!r} is a directory"
    if not parent.is_dir():
        return f"{flag}: directory {str(parent)!r} does not exist"
    existed = path.exists()
    try:  # really try: os.access says yes to root even on read-only or virtual file systems
        with open(path, "ab"):
            pass
    except OSError as exc:
        return f"{flag}: cannot write to {str(path)!r} ({exc.strerror or exc})"
    if not existed:
        path.unlink()
    return None


def _validate(args, scene) -> str | None:
    """The first bad-input message, checked before anything is simulated or drawn."""
    duration = scene.solver.duration
    if args.color_range is not None and args.color == "none":
        return "--color-range: only used with --color strain or --color speed"
    if args.screenshot is None:
        if args.at is not None:
            return "--at: only used with --screenshot FILE.png"
        width, height = args.frame_size
        output = Path(args.output or "out.mp4")
        problem = _check_writable("--output", output, (".mp4", ".gif"))
        if problem:
            return problem
        if output.suffix.lower() == ".mp4" and (width % 2 or height % 2):
            return f"--size: MP4 (H.264) needs even width and height (got {width}x{height})"
    else:
        if args.output is not None:
            return "--output: not used with --screenshot (which writes one PNG instead of a video)"
        problem = _check_writable("--screenshot", Path(args.screenshot), (".png",))
        if problem:
            return problem
        if args.at is not None and args.at > duration + 1e-12:
            return f"--at: must be within the scene's duration 0..{duration:g} s (got {args.at:g})"
    return None


class _Progress:
    """Frames done, simulated time and estimated wall time left, on stderr."""

    def __init__(self, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        self.start = time.perf_counter()
        self.tty = self.stream.isatty()
        self.last_tenth = -1

    def __call__(self, done, total, sim_time):
        elapsed = time.perf_counter() - self.start
        left = elapsed / done * (total - done)
        width = 24
        filled = int(width * done / total)
        line = (f"[{'#' * filled}{'.' * (width - filled)}] {done}/{total} frames  t={sim_time:.3f} s  "
                f"{elapsed:.1f} s elapsed, ~{left:.1f} s left")
        if self.tty:
            self.stream.write("\r" + line + ("\n" if done == total else ""))
        elif done * 10 // total != self.last_tenth:  # a log file gets a line per 10 %
            self.last_tenth = done * 10 // total
            self.stream.write(line + "\n")
        self.stream.flush()

    def end_line(self):
        if self.tty:
            self.stream.write("\n")


def run(args) -> int:
    try:
        scene = scene_from_args(args)
        camera = {f"camera.{k}": getattr(args, f"camera_{k}") for k in ("position", "focal_point", "view_up")}
        scene = scene.with_values({k: v for k, v in camera.items() if v is not None})
    except SceneError as exc:
        message = str(exc)
        if message.startswith("camera."):
            message = "--camera-" + message[len("camera."):].split(":", 1)[0].replace("_", "-") + ": " + message
        return _fail(message, 2)
    problem = _validate(args, scene)
    if problem:
        return _fail(problem, 2)

    from ..core.simulation import Simulation
    from ..render.quiet import quiet_vtk
    from ..render.recording import VideoRecorder, frame_count, still
    from ..render.view import DisplayOptions, SceneView, info_text, make_plotter

    quiet_vtk()
    options = DisplayOptions(springs=args.springs, particles=args.particles, color=args.color,
                             show_text=not args.no_text, color_range=args.color_range)
    sim = Simulation.from_scene(scene)
    if args.script is not None:
        from ..core.interaction import load_script

        try:
            sim.play(load_script(args.script, sim.model.num_particles))
        except SceneError as exc:
            return _fail(f"--script: {exc}", 2)
    width, height = args.frame_size
    # MSAA triples a large frame's software-rendering time, and H.264 softens edges anyway:
    # stills and small videos get it, large videos do not
    smooth = args.screenshot is not None or width * height <= SMOOTH_VIDEO_PIXELS
    plotter = make_plotter(args.frame_size, anti_aliasing=smooth)
    view = SceneView(plotter, sim.model, options, camera=scene.camera, info=info_text(sim))
    view.follow_hand(sim)  # grab spring and pins, from the scene or a --script
    start = time.perf_counter()
    try:
        if args.screenshot is not None:
            try:
                still(sim, view, plotter, args.at or 0.0, args.screenshot)
            except SimulationDiverged as exc:
                return _fail(str(exc), 3)
            print(f"wrote {args.screenshot} ({width}x{height}, t={sim.time:.3f} s) "
                  f"in {time.perf_counter() - start:.1f} s wall")
            return 0
        output = args.output or "out.mp4"
        frames = frame_count(scene.solver.duration, args.fps)
        recorder = VideoRecorder(sim, view, plotter, output, args.fps)
        progress = _Progress()
        try:
            recorder.record(frames, progress)
        except SimulationDiverged as exc:
            progress.end_line()
            print(f"wrote {recorder.frames_written} of {frames} frames to {output} before the divergence",
                  file=sys.stderr)
            return _fail(str(exc), 3)
        except OSError as exc:  # e.g. the disk filled up while encoding
            progress.end_line()
            return _fail(f"--output: writing {output!r} failed ({exc})", 1)
        wall = time.perf_counter() - start
        print(f"wrote {frames} frames ({width}x{height}, {args.fps:g} fps, {sim.time:.3f} s simulated) "
              f"to {output} in {wall:.1f} s wall")
        return 0
    finally:
        plotter.close()
