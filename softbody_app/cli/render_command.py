"""``softbody render``: draw a scene offscreen to an MP4/GIF video or a PNG still (no X server needed).

The scene flags are those of ``softbody simulate``, except that ``--size`` here is the frame
size WxH in pixels; the cube's edge length is ``--cube-size``.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..core.errors import SceneError, SimulationDiverged
from ..fileio import failure_message, writable_problem
from .failure import fail
from .progress import Progress
from .scene_args import parse_vector, add_scene_arguments, preflight, scene_from_args
from .simulate_command import add_progress_arguments
from .stop import NoStops

COLOR_MODES = ("none", "strain", "speed")
#: videos up to this many pixels per frame (640x480) are anti-aliased; stills always are
SMOOTH_VIDEO_PIXELS = 640 * 480
#: wall time (s) to draw and encode one pixel of one frame: 60 frames took 0.44 s each at
#: 1280x720, 0.63 s at 1920x1080 and 0.10 s at 640x480 with MSAA on this (busy, 2-core) host
SECONDS_PER_PIXEL_FRAME = 0.35e-6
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


#: frame rates an encoder takes (ffmpeg fails on 1e-9 fps; inf fps has no frame count)
FPS_RANGE = (1.0, 1000.0)


def _frame_rate(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of frames per second (got {text!r})") from None
    low, high = FPS_RANGE
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"must be frames per second in [{low:g}, {high:g}] (got {text!r})")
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
    if not (math.isfinite(low) and math.isfinite(high)):  # a colour scale needs finite ends
        raise argparse.ArgumentTypeError(f"must be two finite numbers LOW,HIGH (got {text!r})")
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
                    "the frame size here, the cube's edge length is --cube-size. Exit codes: 0 done, "
                    "2 bad input, 3 diverged, 130/143 stopped by SIGINT/SIGTERM (the frames so far "
                    "kept as a playable video).",
        conflict_handler="resolve")  # lets our --size (pixels) replace the scene's --size (m)
    add_scene_arguments(parser)
    parser.add_argument("--cube-size", dest="size", type=float, default=None, metavar="SIZE",
                        help="cube edge length, m (the scene flag --size of `softbody simulate`)")
    out = parser.add_argument_group("video")
    out.add_argument("--fps", type=_frame_rate, default=30.0, help="frames per simulated second (default 30)")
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
    add_progress_arguments(out)
    parser.set_defaults(run=run, size_flag="--cube-size")
    return parser


def _fail(message: str, code: int = 2) -> int:
    return fail("render", message, code)


def _check_writable(flag: str, path, suffixes) -> str | None:
    """An error message if ``path`` cannot be written as one of ``suffixes``, else None."""
    return writable_problem(flag, path, suffixes)


def _validate(args, scene) -> str | None:
    """The first bad-input message, checked before anything is simulated or drawn."""
    duration = scene.solver.duration
    cam = scene.camera
    if cam.position is not None and cam.focal_point is not None:
        problem = camera_problem(cam.position, cam.focal_point, cam.view_up or (0.0, 1.0, 0.0))
        if problem and (cam.view_up is not None or "view-up" not in problem):
            return problem
    if args.color_range is not None and args.color == "none":
        return "--color-range: only used with --color strain or --color speed"
    if args.screenshot is None:
        if args.at is not None:
            return "--at: only used with --screenshot FILE.png"
        width, height = args.frame_size
        output = args.output if args.output is not None else "out.mp4"
        problem = _check_writable("--output", output, (".mp4", ".gif"))
        if problem:
            return problem
        if Path(output).suffix.lower() == ".mp4" and (width % 2 or height % 2):
            return f"--size: MP4 (H.264) needs even width and height (got {width}x{height})"
    else:
        if args.output is not None:
            return "--output: not used with --screenshot (which writes one PNG instead of a video)"
        problem = _check_writable("--screenshot", args.screenshot, (".png",))
        if problem:
            return problem
        if args.at is not None and args.at > duration + 1e-12:
            return f"--at: must be within the scene's duration 0..{duration:g} s (got {args.at:g})"
    return None


def camera_problem(position, focal_point, view_up) -> str | None:
    """A message if the camera cannot show anything: no view direction, or up along it."""
    position, focal_point, up = (np.asarray(v, float) for v in (position, focal_point, view_up))
    direction = focal_point - position
    scale = max(np.linalg.norm(position), np.linalg.norm(focal_point), 1.0)
    if np.linalg.norm(direction) <= 1e-9 * scale:
        return (f"--camera-position: must differ from the focal point (both at "
                f"{','.join(f'{c:g}' for c in position)}), or there is no view direction")
    if np.linalg.norm(np.cross(up, direction)) <= 1e-9 * np.linalg.norm(up) * np.linalg.norm(direction):
        return (f"--camera-view-up: must not be parallel to the view direction "
                f"{','.join(f'{c:.3g}' for c in direction / np.linalg.norm(direction))} "
                f"(got {','.join(f'{c:g}' for c in up)}), or the picture has no up")
    return None


def _say_estimate(args, scene, found) -> None:
    """The stepping estimate plus the drawing, on stderr where the render takes over ~10 s."""
    from ..core.preflight import LONG_RUN_SECONDS, format_seconds
    from ..render.recording import frame_count

    frames = 1 if args.screenshot is not None else frame_count(scene.solver.duration, args.fps)
    if args.screenshot is not None:  # a still steps only to --at
        steps = round((args.at or 0.0) / scene.solver.dt)
        found = dataclasses.replace(found, steps=steps, seconds=found.seconds * steps / max(1, found.steps))
    width, height = args.frame_size
    drawing = frames * width * height * SECONDS_PER_PIXEL_FRAME
    if found.seconds + drawing > LONG_RUN_SECONDS:
        print(f"softbody render: estimate: {found.describe()} of stepping, and {frames} frames of "
              f"{width}x{height} to draw, about {format_seconds(drawing)}: "
              f"{format_seconds(found.seconds + drawing)} in all (stop with Ctrl+C)", file=sys.stderr)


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
    try:
        found = preflight("render", scene, say=False)
    except SceneError as exc:
        return _fail(str(exc), 2)
    if args.script is not None:  # the file and its events, before the model is built
        from ..core.interaction import load_script

        try:
            load_script(args.script)
        except SceneError as exc:
            return _fail(f"--script: {exc}", 2)
    _say_estimate(args, scene, found)
    stops = getattr(args, "stops", None) or NoStops()
    if args.screenshot is None and scene.solver.dt > 1.0 / args.fps * (1 + 1e-9):
        print(f"softbody render: note: dt = {scene.solver.dt:g} s is longer than a frame "
              f"(1/{args.fps:g} s): about {scene.solver.dt * args.fps:.3g} frames in a row show the "
              f"same state", file=sys.stderr)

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
    try:
        view = SceneView(plotter, sim.model, options, camera=scene.camera, info=info_text(sim))
        view.follow_hand(sim)  # grab spring and pins, from the scene or a --script
        problem = camera_problem(*plotter.camera_position)
        if problem:  # a blank picture is no picture: refuse before drawing a frame
            return _fail(problem, 2)
        start = time.perf_counter()
        if args.screenshot is not None:
            try:  # not deferred: the stepping to --at is the long part, and a still has no "so far"
                still(sim, view, plotter, args.at or 0.0, args.screenshot)
            except SimulationDiverged as exc:
                return _fail(str(exc), 3)
            except OSError as exc:  # e.g. a full disk: the old file, if any, is untouched
                return _fail(failure_message("--screenshot", args.screenshot, exc), 2)
            print(f"wrote {args.screenshot} ({width}x{height}, t={sim.time:.3f} s) "
                  f"in {time.perf_counter() - start:.1f} s wall")
            return 0
        output = args.output if args.output is not None else "out.mp4"
        frames = frame_count(scene.solver.duration, args.fps)
        recorder = VideoRecorder(sim, view, plotter, output, args.fps)
        progress = Progress(frames, "frames", enabled=args.progress is not False)
        try:
            with stops.deferred():
                recorder.record(frames, progress, should_stop=lambda: stops.requested)
        except SimulationDiverged as exc:
            progress.end_line()
            kept = (f"wrote {recorder.frames_written} of {frames} frames to {output} (a playable video "
                    f"up to t={sim.time:.3f} s)" if recorder.frames_written else f"{output} not written")
            print(f"softbody render: {kept} before the divergence", file=sys.stderr)
            return _fail(str(exc), 3)
        except OSError as exc:  # e.g. the disk filled up while encoding
            progress.end_line()
            return _fail(failure_message("--output", output, exc), 2)
        progress.end_line()
        wall = time.perf_counter() - start
        if stops.requested:
            kept = (f"wrote {recorder.frames_written} of {frames} frames to {output} (a playable video "
                    f"up to t={sim.time:.3f} s)" if recorder.frames_written else f"{output} not written")
            return _fail(f"interrupted by {stops.name}; {kept}", stops.exit_code)
        print(f"wrote {frames} frames ({width}x{height}, {args.fps:g} fps, {sim.time:.3f} s simulated) "
              f"to {output} in {wall:.1f} s wall")
        return 0
    finally:
        plotter.close()
