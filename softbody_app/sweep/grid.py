"""The sweep's grid: ``--vary KEY=VALUES`` parsed into parameters, and every point's scene.

KEY is a dotted scene key (any the scene validator knows, e.g. ``solver.dt``,
``springs.shear.stiffness``, ``colliders[0].radius``) or a scene flag's name (``dt``,
``spring-k``, ``friction``, ``terrain`` ...).  VALUES is a comma list, ``start:stop:count``
(linear) or ``start:stop:log:count`` (geometric).  Vector keys take a ``;`` list of ``X,Y,Z``;
``terrain`` (``colliders``) takes terrain names, ``+`` joining several and ``none`` for none.
"""
from __future__ import annotations

import dataclasses
import difflib
import itertools
import math
import re
from dataclasses import dataclass

import numpy as np

from ..core.errors import SceneError
from ..core.scene import (SPRING_TYPE_NAMES, TERRAIN_NAMES, Body, Collider, Scene, scene_from_dict,
                          scene_to_dict)

#: the most points a grid may have: a larger one is refused from its --vary counts, before
#: any scene is built (docs/robustness.md, "Sweeps")
MAX_POINTS = 10_000
#: a generated grid value keeps this many significant digits, so 0:1:11 gives 0.3, not 0.30000000000000004
SIGNIFICANT_DIGITS = 12
_COLLIDER_FIELD = re.compile(r"colliders\[(\d+)\]\.(\w+)")
_BODY_FIELD = re.compile(r"bodies\.(\d+)\.([\w.]+)")


def _scene_keys(cls=Scene, prefix="") -> dict:
    """Every dotted key of a scene with its validator metadata (colliders: kind ``colliders``)."""
    keys = {}
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        if f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(f.default_factory):
            keys.update(_scene_keys(f.default_factory, key + "."))
        elif f.metadata.get("kind") == "bodies":  # the first body as body.KEY and springs.KEY
            for name, meta in _scene_keys(Body).items():
                keys[name if name.startswith("springs.") else f"body.{name}"] = meta
        else:
            keys[key] = dict(f.metadata)
    return keys


SCENE_KEYS = _scene_keys()
_BODY_META = _scene_keys(Body)
_COLLIDER_META = {f.name: dict(f.metadata) for f in dataclasses.fields(Collider)}


def _flag_shorthands() -> dict:
    """Flag name (as typed on the command line) -> the dotted keys it sets."""
    from ..cli.scene_args import SCENE_FLAGS

    out = {}
    for name, (key, _kind, _text) in SCENE_FLAGS.items():
        if key is not None:
            out[name.replace("_", "-")] = (key,)
    out["cube-size"] = out["size"]
    out["spring-k"] = tuple(f"springs.{t}.stiffness" for t in SPRING_TYPE_NAMES)
    out["damper-k"] = tuple(f"springs.{t}.damping" for t in SPRING_TYPE_NAMES)
    out["terrain"] = ("colliders",)
    return out


SHORTHANDS = _flag_shorthands()


@dataclass(frozen=True)
class Parameter:
    """One varied quantity: the name the user gave, the scene keys it sets, its values."""
    name: str
    keys: tuple
    spec: str
    values: tuple

    def scene_values(self, value) -> dict:
        """Dotted key -> scene value for one of this parameter's values."""
        if self.keys == ("colliders",):
            value = [] if value == "none" else [{"type": t} for t in value.split("+")]
        elif isinstance(value, tuple):
            value = list(value)
        return {key: value for key in self.keys}


def _meta_of(key: str):
    m = _COLLIDER_FIELD.fullmatch(key)
    if m:
        return _COLLIDER_META.get(m.group(2))
    m = _BODY_FIELD.fullmatch(key)
    if m:
        return _BODY_META.get(m.group(2))
    return SCENE_KEYS.get(key)


def _unknown_key(name: str) -> SceneError:
    known = sorted(SCENE_KEYS) + sorted(SHORTHANDS)
    close = difflib.get_close_matches(name, known, n=1)
    hint = f"did you mean {close[0]}? " if close else ""
    return SceneError(f"unknown scene key {name!r} ({hint}allowed: a dotted scene key such as "
                      f"solver.dt or springs.shear.stiffness, colliders[I].FIELD, bodies.I.FIELD, or a flag name: "
                      f"{', '.join(sorted(SHORTHANDS))})")


def _round(value: float) -> float:
    return float(f"{value:.{SIGNIFICANT_DIGITS}g}")


def _range(text: str) -> list | None:
    """Values of ``start:stop:count`` or ``start:stop:log:count``, None if ``text`` is not a range."""
    parts = text.split(":")
    if len(parts) not in (3, 4):
        return None
    if len(parts) == 4 and parts[2].strip() != "log":
        raise SceneError(f"a range is start:stop:count or start:stop:log:count (got {text!r})")
    try:
        start, stop = float(parts[0]), float(parts[1])
        count = int(parts[-1])
    except ValueError:
        raise SceneError(f"a range is start:stop:count or start:stop:log:count with numbers "
                         f"and an integer count (got {text!r})") from None
    if count < 1 or not (math.isfinite(start) and math.isfinite(stop)):
        raise SceneError(f"a range needs finite ends and a count >= 1 (got {text!r})")
    if count > MAX_POINTS:  # refused before the values exist
        raise SceneError(f"a range has at most {MAX_POINTS} values, the grid's cap (got {count})")
    if len(parts) == 4:
        if not (start > 0 and stop > 0):
            raise SceneError(f"a log range needs start and stop > 0 (got {text!r})")
        values = np.geomspace(start, stop, count)
    else:
        values = np.linspace(start, stop, count)
    return [_round(float(v)) for v in values]


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise SceneError(f"must be a comma list of numbers, start:stop:count or "
                         f"start:stop:log:count (got {text!r})") from None
    return value


def parse_values(key: str, meta: dict, text: str) -> tuple:
    """The values of ``text`` for a key of validator kind ``meta['kind']`` (not yet range-checked)."""
    kind = meta["kind"]
    text = text.strip()
    if not text:
        raise SceneError("no values (give a comma list, start:stop:count or start:stop:log:count)")
    if kind in ("float", "int"):
        values = _range(text)
        if values is None:
            values = [_number(p.strip()) for p in text.split(",")]
        if kind == "int":
            if not all(math.isfinite(v) and v == int(v) for v in values):
                raise SceneError(f"{key} takes integers (got {', '.join(f'{v:g}' for v in values)})")
            values = [int(v) for v in values]
        return tuple(values)
    if kind == "vec3":
        out = []
        for part in text.split(";"):
            try:
                vec = tuple(float(c) for c in part.split(","))
            except ValueError:
                vec = ()
            if len(vec) != 3:
                raise SceneError(f"{key} takes a ';' list of X,Y,Z vectors (got {part.strip()!r})")
            out.append(vec)
        return tuple(out)
    if kind == "bool":
        words = {"true": True, "false": False}
        parts = [p.strip().lower() for p in text.split(",")]
        if not all(p in words for p in parts):
            raise SceneError(f"{key} takes true or false (got {text!r})")
        return tuple(words[p] for p in parts)
    if kind == "colliders":
        parts = [p.strip() for p in text.split(",")]
        for part in parts:
            names = part.split("+")
            if part != "none" and not all(n in TERRAIN_NAMES for n in names):
                raise SceneError(f"{key} takes none or terrain names {', '.join(TERRAIN_NAMES)}, "
                                 f"'+' joining several (got {part!r})")
        return tuple(parts)
    return tuple(p.strip() for p in text.split(","))  # choice and str: the validator checks them


def parse_vary(text: str) -> Parameter:
    """A ``Parameter`` from one ``--vary KEY=VALUES``; ``SceneError`` (one line) if bad."""
    if "=" not in text:
        raise SceneError(f"--vary: must be KEY=VALUES (got {text!r})")
    name, spec = (s.strip() for s in text.split("=", 1))
    try:
        keys = SHORTHANDS.get(name, (name,))
        meta = _meta_of(keys[0])
        if meta is None:
            raise _unknown_key(name)
        values = parse_values(name, meta, spec)
    except SceneError as exc:
        raise SceneError(f"--vary {text}: {exc}") from None
    return Parameter(name, keys, spec, values)


def apply_values(scene: Scene, values: dict) -> Scene:
    """A validated copy of ``scene`` with dotted keys set (``colliders[I].FIELD`` too).

    ``body.KEY`` and ``springs.KEY`` (and the flag names) are the first body's, as in
    ``simulate``; ``bodies.I.KEY`` any body's, in a scene of one body or of several.
    """
    rest = {}
    colliders = None
    for key, value in values.items():
        m = _COLLIDER_FIELD.fullmatch(key)
        if not m:
            rest[key] = value
            continue
        if colliders is None:
            colliders = [dict(c) for c in scene_to_dict(scene).get("colliders", [])]
        index, name = int(m.group(1)), m.group(2)
        if index >= len(colliders):
            raise SceneError(f"{key}: the scene has {len(colliders)} colliders")
        colliders[index][name] = value
    if colliders is not None:
        rest["colliders"] = colliders
    try:
        return scene.with_values(rest)
    except SceneError:
        raise
    except (TypeError, ValueError, AttributeError, KeyError) as exc:  # a key that is not a table
        raise SceneError(f"{', '.join(rest)}: cannot be set on this scene ({exc})") from None


@dataclass(frozen=True)
class Point:
    """One grid point: its index in the grid (row-major over the --vary order) and its scene."""
    index: int
    values: dict      #: parameter name -> value
    scene: Scene
    seconds: float = 0.0  #: the preflight's estimate of its stepping (s), as simulate says it


def grid_size(parameters) -> int:
    return math.prod(len(p.values) for p in parameters)


def check_size(parameters) -> int:
    """The grid's point count from the --vary counts alone; ``SceneError`` over ``MAX_POINTS``."""
    total = grid_size(parameters)
    if total > MAX_POINTS:
        counts = " x ".join(str(len(p.values)) for p in parameters)
        raise SceneError(f"--vary: the grid has {counts} = {total} points; allowed: at most "
                         f"{MAX_POINTS} (split it into several sweeps)")
    return total


def build_points(scene: Scene, parameters, preflight: bool = True) -> list:
    """Every point of the grid, each scene validated; ``SceneError`` naming the --vary if one is bad.

    ``preflight``: each point must also pass ``simulate``'s checks before any work
    (``core.preflight.check_scene``: a step that fits the duration, a start outside every
    collider and below the speed limit, a body that fits in memory).
    """
    check_size(parameters)
    names = [p.name for p in parameters]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise SceneError(f"--vary {dup}: given twice")
    keys = [k for p in parameters for k in p.keys]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise SceneError(f"--vary: {dup} is set by two --vary options")
    # each distinct value once first, so that an error names the value that is wrong
    for p in parameters:
        for value in dict.fromkeys(p.values):
            try:
                apply_values(scene, p.scene_values(value))
            except SceneError as exc:
                raise SceneError(f"--vary {p.name}={p.spec}: {exc}") from None
    check = _preflight() if preflight else None
    points = []
    for index, combo in enumerate(itertools.product(*(p.values for p in parameters))):
        values, scene_values = {}, {}
        for p, value in zip(parameters, combo):
            values[p.name] = value
            scene_values.update(p.scene_values(value))
        try:
            point_scene = apply_values(scene, scene_values)
            seconds = check(point_scene) if check else 0.0
        except SceneError as exc:
            shown = ", ".join(f"{k}={_show(v)}" for k, v in values.items())
            raise SceneError(f"--vary: grid point {index} ({shown}): {exc}") from None
        points.append(Point(index, values, point_scene, seconds))
    return points


def _preflight():
    """``simulate``'s checks of one scene, with the free memory read once for the grid."""
    from ..core import preflight as checks
    from ..core.simulation import SPEED_LIMIT

    available = checks.available_memory()
    seen = {}

    def check(scene) -> float:
        """The point's estimated stepping time (s), or ``SceneError``."""
        # points that differ only in values the checks do not read share one verdict
        key = repr((scene.solver.dt, scene.solver.duration, scene.solver.integrator,
                    scene.bodies, scene.colliders, scene.contact.tolerance))
        if key not in seen:
            try:
                seen[key] = checks.check_scene(scene, speed_limit=SPEED_LIMIT, available=available).seconds
            except SceneError as exc:
                seen[key] = SceneError(str(exc))
        if isinstance(seen[key], SceneError):
            raise seen[key]
        return seen[key]

    return check


def _show(value) -> str:
    if isinstance(value, tuple):
        return ",".join(f"{c:g}" for c in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)
