"""Scene flags shared by ``simulate``, ``render`` and ``bench``: flags override the scene."""
from __future__ import annotations

import argparse

from ..core.scene import INTEGRATOR_NAMES, TERRAIN_NAMES, load_preset, load_scene, preset_names
from ..core.errors import SceneError

# flag -> (dotted scene key, parser, help)
_FLOAT = float


def parse_vector(text):
    """argparse type for X,Y,Z."""
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be three numbers X,Y,Z (got {text!r})") from None
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"must be three numbers X,Y,Z (got {text!r})")
    return values


def _number(text):
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number (got {text!r})") from None


def _tolerance(text):
    """argparse type for an absolute tolerance: A (m and m/s) or AX,AV."""
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (1, 2):
        raise argparse.ArgumentTypeError(f"must be a number or two numbers AX,AV (m, m/s) (got {text!r})")
    return values[0] if len(values) == 1 else values


def _integer(text):
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer (got {text!r})") from None


SCENE_FLAGS = {
    "integrator": ("solver.integrator", str, f"time integrator: {', '.join(INTEGRATOR_NAMES)}"),
    "dt": ("solver.dt", _number, "time step, s (dopri5, dop853: the first trial step and upper bound)"),
    "rtol": ("solver.rtol", _number, "dopri5, dop853: relative tolerance per step (default 1e-6)"),
    "atol": ("solver.atol", _tolerance, "dopri5, dop853: absolute tolerance, m and m/s: A or AX,AV "
                                        "(default: rtol's value)"),
    "duration": ("solver.duration", _number, "simulated time, s"),
    "n": ("body.n", _integer, "particles per edge (>= 2)"),
    "size": ("body.size", _number, "cube edge length, m"),
    "mass": ("body.mass", _number, "mass per particle, kg"),
    "spring_k": (None, _number, "spring coefficient K of every spring type, N/m"),
    "damper_k": (None, _number, "damper coefficient D of every spring type, N s/m"),
    "gravity": ("world.gravity", parse_vector, "gravity X,Y,Z, m/s^2"),
    "center": ("body.center", parse_vector, "cube centre X,Y,Z, m"),
    "rotation": ("body.rotation", _number, "initial rotation about the rotation axis, degrees"),
    "rotation_axis": ("body.rotation_axis", parse_vector, "rotation axis X,Y,Z"),
    "velocity": ("body.velocity", parse_vector, "initial velocity X,Y,Z, m/s"),
    "angular_velocity": ("body.angular_velocity", parse_vector, "initial angular velocity X,Y,Z, rad/s"),
    "restitution": ("contact.restitution", _number, "coefficient of restitution in [0, 1]"),
    "friction": ("contact.friction", _number, "Coulomb friction coefficient (>= 0)"),
    "newton_tolerance": ("solver.newton_tolerance", _number, "implicit: Newton stop, m/s"),
    "linearized": ("solver.linearized", None, "implicit: one Newton iteration (Baraff & Witkin)"),
    "coarse_level": ("solver.coarse_level", str, "implicit: two-level CG preconditioner, auto, on or off"),
}


def add_scene_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("scene")
    source = group.add_mutually_exclusive_group()
    source.add_argument("--scene", metavar="FILE", help="scene TOML file")
    source.add_argument("--preset", metavar="NAME",
                        help=f"preset scene: {', '.join(preset_names())} (default plane)")
    group.add_argument("--terrain", metavar="NAMES",
                       help=f"replace the colliders: none or a comma list of {', '.join(TERRAIN_NAMES)}")
    for name, (_key, kind, text) in SCENE_FLAGS.items():
        flags = ["--" + name.replace("_", "-")]
        if name == "size":
            flags.append("--cube-size")  # render's --size is the frame size
        if kind is None:
            group.add_argument(*flags, action="store_true", default=None, help=text)
        else:
            group.add_argument(*flags, dest=name, type=kind, default=None, help=text,
                               metavar=name.split("_")[-1].upper() if kind is not parse_vector else "X,Y,Z")


def scene_from_args(args):
    """The scene named by ``--scene``/``--preset`` with the flags applied; ``SceneError`` if bad."""
    if args.scene:
        scene = load_scene(args.scene)
    else:
        try:
            scene = load_preset(args.preset or "plane")
        except SceneError as exc:
            raise SceneError(f"--{exc}") from None
    values = {}
    for name, (key, _kind, _text) in SCENE_FLAGS.items():
        value = getattr(args, name, None)
        if value is None or key is None:
            continue
        values[key] = value
    for name, field in (("spring_k", "stiffness"), ("damper_k", "damping")):
        value = getattr(args, name, None)
        if value is not None:
            for kind in ("structural", "shear", "bending"):
                values[f"springs.{kind}.{field}"] = value
    if getattr(args, "terrain", None) is not None:
        names = [t.strip() for t in args.terrain.split(",") if t.strip()]
        bad = [t for t in names if t not in TERRAIN_NAMES] if names != ["none"] else []
        if bad or not names:
            raise SceneError(f"--terrain: must be none or a comma list of {', '.join(TERRAIN_NAMES)} "
                             f"(got {args.terrain!r})")
        values["colliders"] = [] if names == ["none"] else [{"type": t} for t in names]
    try:
        return scene.with_values(values)
    except SceneError as exc:
        raise SceneError(_with_flag(str(exc))) from None


def _with_flag(message: str) -> str:
    """Name the command-line flag next to the scene key an error is about."""
    key = message.split(":", 1)[0]
    for name, (dotted, _kind, _text) in SCENE_FLAGS.items():
        if dotted == key:
            return f"--{name.replace('_', '-')}: {message}"
    if key.startswith("springs.") and key.endswith(".stiffness"):
        return f"--spring-k: {message}"
    if key.startswith("springs.") and key.endswith(".damping"):
        return f"--damper-k: {message}"
    if key.startswith("colliders"):
        return f"--terrain: {message}"
    if key == "stored frames":
        return f"--save-every: {message.replace('save-every', '--save-every')}"
    return message


def preflight(command: str, scene, frames: int = 0, say: bool = True):
    """Check a scene before any work (``core.preflight``): the estimate, or ``SceneError``
    naming the flag.  Says the estimate on stderr where the run will take over ~10 s
    (unless ``say`` is False: the caller adds its own costs and says it)."""
    import sys

    from ..core import preflight as checks

    try:
        found = checks.check_scene(scene, frames=frames)
    except SceneError as exc:
        raise SceneError(_with_flag(str(exc))) from None
    if say and found.seconds > checks.LONG_RUN_SECONDS:
        print(f"softbody {command}: estimate: {found.describe()} (stop with Ctrl+C)", file=sys.stderr)
    return found


def steps_note(command: str, solver) -> tuple[int, str | None]:
    """The run's whole steps, and a note where the duration had to be shortened to them;
    ``SceneError`` (naming the flag) where dt does not fit the duration."""
    from ..core.preflight import check_duration, whole_steps

    try:
        check_duration(solver)   # first: a dt the clock cannot take has no whole steps
    except SceneError as exc:
        raise SceneError(_with_flag(str(exc))) from None
    steps, exact = whole_steps(solver.duration, solver.dt)
    if exact:
        return steps, None
    return steps, (f"softbody {command}: note: --duration {solver.duration:g} s is not a whole number "
                   f"of dt = {solver.dt:g} s steps; shortened to {steps} step{'s' if steps != 1 else ''}, t = {steps * solver.dt:.6g} s")
