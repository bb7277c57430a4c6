"""Scene description: what to simulate, loaded from and saved to TOML, validated.

A scene is plain data (nested frozen dataclasses); ``build_model`` turns it into a
``Model``.  Every user-facing key is validated here with a one-line ``SceneError``
naming the key and what is allowed.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from .colors import check_color
from .errors import SceneError, shown
from .textfile import read_toml

INTEGRATOR_NAMES = ("explicit-euler", "midpoint", "rk4", "implicit-euler", "dopri5", "dop853")
#: the error-controlled ones: ``solver.dt`` is their first trial step and an upper bound
ADAPTIVE_INTEGRATORS = ("dopri5", "dop853")
#: implicit Euler's CG preconditioner (``ImplicitEuler.coarse_level``)
COARSE_LEVELS = ("auto", "on", "off", "multilevel")
#: "auto" adds the coarse level where a step's h^2 k / m (largest over the particles, k
#: summed over a particle's springs) exceeds this on a body of at least COARSE_MIN_PARTICLES
#: (n >= COARSE_MIN_EDGE); dimensionless, and why these values: docs/implicit-solver.md
COARSE_STIFFNESS_RATIO = 40.0
COARSE_MIN_EDGE = 16
COARSE_MIN_PARTICLES = COARSE_MIN_EDGE ** 3
TERRAIN_NAMES = ("plane", "tilted-plane", "sphere", "bowl")
#: a scene file is a few hundred bytes; anything this large is the wrong file
MAX_SCENE_BYTES = 2 ** 20
SPRING_TYPE_NAMES = ("structural", "shear", "bending")
#: m: a body's lengths, whose cube (its volume) must neither overflow nor underflow float64
MIN_LENGTH, MAX_LENGTH = 1e-100, 1e100


def _vec(*values):
    return tuple(float(v) for v in values)


# --- field metadata: how each key is checked -------------------------------------------
def _num(default, *, low=None, high=None, low_open=False, unit="", doc=""):
    return field(default=default, metadata=dict(kind="float", low=low, high=high,
                                                low_open=low_open, unit=unit, doc=doc))


def _int(default, *, low=None, doc=""):
    return field(default=default, metadata=dict(kind="int", low=low, doc=doc))


def _vec3(default, *, nonzero=False, unit="", doc=""):
    return field(default=default, metadata=dict(kind="vec3", nonzero=nonzero, unit=unit, doc=doc))


def _choice(default, choices, doc=""):
    return field(default=default, metadata=dict(kind="choice", choices=choices, doc=doc))


def _bool(default, doc=""):
    return field(default=default, metadata=dict(kind="bool", doc=doc))


@dataclass(frozen=True)
class SpringType:
    """Coefficients of one spring type; a type with both zero is not built."""
    stiffness: float = _num(2000.0, low=0.0, unit="N/m", doc="spring coefficient K")
    damping: float = _num(60.0, low=0.0, unit="N s/m", doc="damper coefficient D")


@dataclass(frozen=True)
class Springs:
    structural: SpringType = field(default_factory=SpringType)
    shear: SpringType = field(default_factory=SpringType)
    bending: SpringType = field(default_factory=SpringType)


BODY_SHAPES = ("cube", "box", "sphere", "mesh")
#: the keys of each shape besides the ones every body has
_SHAPE_KEYS = {"cube": ("n", "size"), "box": ("dims", "size"), "sphere": ("radius", "spacing"),
               "mesh": ("file", "spacing", "scale")}
#: the keys of the one-cube format's [body] table
ONE_CUBE_BODY_KEYS = ("n", "size", "mass", "center", "rotation", "rotation_axis", "velocity",
                      "angular_velocity", "pinned")
_COMMON_BODY_KEYS = ("shape", "name", "color", "center", "rotation", "rotation_axis", "velocity",
                     "angular_velocity", "pinned", "mass", "density", "youngs_modulus",
                     "damping_ratio", "springs")


@dataclass(frozen=True)
class Body:
    """One body: its shape, placement, start motion and material.

    Material is either ``mass`` (kg per particle) and ``springs`` (K and D per spring, the
    seed's way: a finer lattice is a different body), or ``density``, ``youngs_modulus`` and
    ``damping_ratio``, from which masses and coefficients follow for the lattice spacing (the
    same jelly at every resolution; the default of sphere and mesh bodies)."""
    shape: str = _choice("cube", BODY_SHAPES, doc="cube | box | sphere | mesh")
    name: str = field(default="", metadata=dict(kind="str", doc="a short name (default: body 1, 2, ...)"))
    color: str | None = field(default=None, metadata=dict(kind="color", doc="drawing colour (a colour name or #rrggbb)"))
    n: int = _int(10, low=2, doc="cube: particles per edge")
    dims: tuple | None = field(default=None, metadata=dict(kind="int3", low=2, doc="box: particles along x, y, z"))
    size: object = field(default=4.0, metadata=dict(kind="size", unit="m", doc="cube: edge length; box: [Lx, Ly, Lz]"))
    radius: float | None = _num(None, low=0.0, low_open=True, unit="m", doc="sphere: radius")
    spacing: float | None = _num(None, low=0.0, low_open=True, unit="m",
                                 doc="sphere, mesh: lattice spacing (sphere default: radius / 4.5)")
    file: str | None = field(default=None, metadata=dict(kind="str", doc="mesh: STL, OBJ, PLY, VTK or VTP file, relative to the scene file"))
    scale: float = _num(1.0, low=0.0, low_open=True, doc="mesh: scale factor of the file's coordinates")
    mass: float | None = _num(None, low=0.0, low_open=True, unit="kg",
                              doc="mass of each particle (cube and box default: 1)")
    density: float | None = _num(None, low=0.0, low_open=True, unit="kg/m^3",
                                 doc="material: mass per volume (sphere and mesh default: the reference jelly)")
    youngs_modulus: float | None = _num(None, low=0.0, low_open=True, unit="Pa",
                                        doc="material: Young's modulus along a lattice axis")
    damping_ratio: float | None = _num(None, low=0.0, doc="material: damping ratio of the slowest vibration")
    springs: Springs = field(default_factory=Springs)
    center: tuple = _vec3(_vec(0, 9, 0), unit="m", doc="centre of the body")
    rotation: float = _num(0.0, unit="deg", doc="initial rotation about rotation_axis")
    rotation_axis: tuple = _vec3(_vec(1, 0, 1), nonzero=True, doc="rotation axis (normalised)")
    velocity: tuple = _vec3(_vec(0, 0, 0), unit="m/s", doc="initial linear velocity")
    angular_velocity: tuple = _vec3(_vec(0, 0, 0), unit="rad/s", doc="initial angular velocity about the centre")
    pinned: tuple | None = field(default=None, metadata=dict(
        kind="indices", doc="indices of particles fixed in place (cube: (a n + b) n + c, lattice coordinates a, b, c along x, y, z)"))

    @property
    def uses_material(self) -> bool:
        """Masses and coefficients from density, Young's modulus and damping ratio."""
        if self.density is not None or self.youngs_modulus is not None or self.damping_ratio is not None:
            return True
        return self.shape in ("sphere", "mesh") and self.mass is None

    @property
    def particle_mass(self) -> float:
        return 1.0 if self.mass is None else self.mass


@dataclass(frozen=True)
class BodyContact:
    """Contact between bodies; unset values are the scene's ``[contact]``."""
    restitution: float | None = _num(None, low=0.0, high=1.0, doc="normal coefficient of restitution e")
    friction: float | None = _num(None, low=0.0, doc="Coulomb friction coefficient mu")
    self_contact: bool = _bool(True, doc="a body's surface also collides with itself (false: skip it)")


@dataclass(frozen=True)
class Collider:
    """One static collider: a reference terrain, optionally moved or resized."""
    type: str = _choice("plane", TERRAIN_NAMES, doc="terrain kind")
    point: tuple | None = _vec3(None, unit="m", doc="a point of the plane")
    normal: tuple | None = _vec3(None, nonzero=True, doc="plane normal (normalised)")
    center: tuple | None = _vec3(None, unit="m", doc="sphere or bowl centre")
    radius: float | None = _num(None, low=0.0, low_open=True, unit="m", doc="sphere or bowl radius")


_COLLIDER_KEYS = {"plane": ("point", "normal"), "tilted-plane": ("point", "normal"),
                  "sphere": ("center", "radius"), "bowl": ("center", "radius")}


@dataclass(frozen=True)
class Solver:
    integrator: str = _choice("explicit-euler", INTEGRATOR_NAMES, doc="time integrator")
    dt: float = _num(0.001, low=0.0, low_open=True, unit="s",
                     doc="time step (adaptive integrators: the first trial step and an upper bound)")
    duration: float = _num(5.0, low=0.0, unit="s", doc="simulated time")
    newton_tolerance: float = _num(1e-4, low=0.0, low_open=True, unit="m/s",
                                   doc="implicit: stop Newton when no particle's backward Euler "
                                       "residual exceeds this (shrinking as dt^2 below dt = 1 ms)")
    max_newton_iterations: int = _int(50, low=1, doc="implicit: Newton iteration cap per step")
    cg_tolerance: float = _num(1e-3, low=0.0, low_open=True,
                               doc="implicit: relative residual at which each CG solve stops")
    linearized: bool = _bool(False, doc="implicit: one Newton iteration, Baraff & Witkin's linearised step")
    rtol: float = _num(1e-6, low=1e-14, high=1.0,
                       doc="adaptive: relative tolerance of the error per step (at least 100 times "
                           "float64's round-off)")
    atol: object = field(default=None, metadata=dict(
        kind="atol", doc="adaptive: absolute tolerance, m for positions and m/s for velocities: "
                         "a number or [atol_x, atol_v] (default: rtol's value)"))
    coarse_level: str = _choice("auto", COARSE_LEVELS,
                                doc="implicit: CG preconditioner's coarse level (on: two-level, "
                                    "multilevel: V-cycle over the lattice hierarchy); auto: two-level where h^2 k/m > "
                                    f"{COARSE_STIFFNESS_RATIO:g} and n >= {COARSE_MIN_EDGE}")
    threads: int | None = field(default=None, metadata=dict(
        kind="threads", doc="threads a step uses (default: every core; one below "
                            "a small-scene threshold); the results do not depend on it"))


@dataclass(frozen=True)
class Contact:
    restitution: float = _num(0.8, low=0.0, high=1.0, doc="normal coefficient of restitution e")
    friction: float = _num(0.3, low=0.0, doc="Coulomb friction coefficient mu")
    tolerance: float = _num(0.01, low=0.0, low_open=True, unit="m",
                            doc="contact distance and allowed penetration")
    restitution_threshold: float = _num(0.5, low=0.0, unit="m/s",
                                        doc="approach speed below which contact is inelastic (quiet resting)")


@dataclass(frozen=True)
class World:
    gravity: tuple = _vec3(_vec(0, -9.8, 0), unit="m/s^2", doc="gravitational acceleration")


@dataclass(frozen=True)
class Camera:
    """Optional view for rendering; unset fields are chosen to frame the scene."""
    position: tuple | None = _vec3(None, unit="m", doc="camera position")
    focal_point: tuple | None = _vec3(None, unit="m", doc="point looked at")
    view_up: tuple | None = _vec3(None, nonzero=True, doc="up direction on screen")


@dataclass(frozen=True)
class Scene:
    title: str = field(default="", metadata=dict(kind="str", doc="a short name"))
    bodies: tuple = field(default=(Body(),), metadata=dict(kind="bodies"))
    colliders: tuple = field(default=(), metadata=dict(kind="colliders"))
    solver: Solver = field(default_factory=Solver)
    contact: Contact = field(default_factory=Contact)
    body_contact: BodyContact = field(default_factory=BodyContact)
    world: World = field(default_factory=World)
    camera: Camera = field(default_factory=Camera)

    @property
    def body(self) -> Body:
        """The first body (the only one of a one-body scene)."""
        return self.bodies[0]

    @property
    def springs(self) -> Springs:
        """The first body's springs."""
        return self.bodies[0].springs

    @property
    def terrain(self) -> str:
        """The terrain name when the scene has at most one collider, else ``"custom"``."""
        if not self.colliders:
            return "none"
        if len(self.colliders) == 1:
            return self.colliders[0].type
        return "custom"

    def replace(self, **sections) -> "Scene":
        """A copy with whole sections or top-level fields replaced."""
        return dataclasses.replace(self, **sections)

    def with_values(self, values: dict) -> "Scene":
        """A validated copy with dotted keys changed, e.g. ``{"solver.dt": 0.002}``.

        A body's keys are ``bodies.<i>.<key>`` (``bodies.1.springs.shear.stiffness``);
        ``body.<key>`` and ``springs.<key>`` are the first body's."""
        data = scene_to_dict(self)
        legacy = "body" in data and not any(k.split(".")[0] == "bodies" for k in values)
        if not legacy:  # errors then name the keys as given: body.n, not bodies[0].n
            data = _legacy_to_bodies(data)
        for dotted, value in values.items():
            parts = dotted.split(".")
            if not legacy and parts[0] == "body":
                parts = ["bodies", "0"] + parts[1:]
            elif not legacy and parts[0] == "springs":
                parts = ["bodies", "0", "springs"] + parts[1:]
            target = data
            *parents, leaf = parts
            for depth, key in enumerate(parents):
                if isinstance(target, list):
                    section = parts[depth - 1] if depth else "item"
                    what = "body" if section == "bodies" else section.rstrip("s")
                    if not (key.isdigit() and int(key) < len(target)):
                        allowed = f"allowed: 0..{len(target) - 1}" if target else "the list is empty"
                        raise SceneError(f"{dotted}: there is no {what} {key} ({allowed})")
                    target = target[int(key)]
                else:
                    target = target.setdefault(key, {})
                if not isinstance(target, (dict, list)):  # solver.dt.x: dt is a number, not a table
                    raise SceneError(f"{dotted}: {'.'.join(parts[:depth + 1])} is a value, not a table "
                                     f"(allowed: {'.'.join(parts[:depth + 1])} itself)")
            if isinstance(target, list):
                raise SceneError(f"{dotted}: {'.'.join(parents)} is a list; name an item by its index "
                                 f"(allowed: {'.'.join(parents)}.<i>.<key>)")
            target[leaf] = value
        return scene_from_dict(data)


# --- validation --------------------------------------------------------------------------
def _allowed_range(meta) -> str:
    low, high = meta.get("low"), meta.get("high")
    if low is not None and high is not None:
        return f"a number in [{low:g}, {high:g}]"
    if low is not None:
        return f"a number {'>' if meta.get('low_open') else '>='} {low:g}"
    return "a number"


def _check_value(path: str, value, meta):
    kind = meta["kind"]
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(f"{path}: must be {_allowed_range(meta)} (got {shown(value)})")
        value = float(value)
        low, high = meta.get("low"), meta.get("high")
        bad = not math.isfinite(value)
        if low is not None and (value < low or (meta.get("low_open") and value == low)):
            bad = True
        if high is not None and value > high:
            bad = True
        if bad:
            unit = f" {meta['unit']}" if meta.get("unit") else ""
            raise SceneError(f"{path}: must be {_allowed_range(meta)}{unit} (got {value:g})")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise SceneError(f"{path}: must be an integer >= {meta['low']} (got {shown(value)})")
        if meta.get("low") is not None and value < meta["low"]:
            raise SceneError(f"{path}: must be an integer >= {meta['low']} (got {value})")
        return int(value)
    if kind == "threads":
        from .parallel import check_threads

        try:
            return check_threads(value, path)
        except ValueError as exc:
            raise SceneError(str(exc)) from None
    if kind == "vec3":
        ok = (isinstance(value, (list, tuple)) and len(value) == 3
              and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in value))
        if not ok or not all(math.isfinite(float(c)) for c in value):
            raise SceneError(f"{path}: must be a list of 3 finite numbers [x, y, z] (got {shown(value)})")
        if meta.get("nonzero") and not any(float(c) != 0.0 for c in value):
            raise SceneError(f"{path}: must be a non-zero vector (got {list(value)!r})")
        if meta.get("nonzero") and not 0.0 < sum(float(c) * float(c) for c in value) < math.inf:
            # it is normalised: a length whose square under- or overflows float64 gives 0 or NaN
            raise SceneError(f"{path}: must be a direction of length between 1e-150 and 1e150 "
                             f"(got {list(value)!r})")
        return _vec(*value)
    if kind == "choice":
        if value not in meta["choices"]:
            raise SceneError(f"{path}: must be one of {', '.join(meta['choices'])} (got {shown(value)})")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise SceneError(f"{path}: must be true or false (got {shown(value)})")
        return value
    if kind == "indices":
        ok = isinstance(value, (list, tuple)) and all(
            isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in value)
        if not ok:
            raise SceneError(f"{path}: must be a list of particle indices (integers >= 0) (got {shown(value)})")
        return tuple(sorted(set(int(i) for i in value)))
    if kind == "size":
        if isinstance(value, (list, tuple)):
            value = _check_value(path, value, dict(kind="vec3"))
            if not all(c > 0.0 for c in value):
                raise SceneError(f"{path}: must be positive lengths [Lx, Ly, Lz] in m (got {list(value)!r})")
            return value
        return _check_value(path, value, dict(kind="float", low=0.0, low_open=True, unit="m"))
    if kind == "atol":
        if value is None:  # unset (with_values from the GUI's empty field): rtol's value
            return None
        if isinstance(value, (list, tuple)):
            ok = (len(value) == 2 and all(isinstance(c, (int, float)) and not isinstance(c, bool)
                                          and math.isfinite(c) and c > 0 for c in value))
            if not ok:
                raise SceneError(f"{path}: must be a number > 0 or a pair [atol_x m, atol_v m/s] "
                                 f"of numbers > 0 (got {list(value)!r})")
            return _vec(*value)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
            raise SceneError(f"{path}: must be a number > 0 (m and m/s) or a pair [atol_x m, atol_v m/s] "
                             f"(got {value!r})")
        return float(value)
    if kind == "int3":
        ok = (isinstance(value, (list, tuple)) and len(value) == 3
              and all(isinstance(c, int) and not isinstance(c, bool) and c >= meta["low"] for c in value))
        if not ok:
            raise SceneError(f"{path}: must be a list of 3 integers >= {meta['low']} [nx, ny, nz] (got {shown(value)})")
        return tuple(int(c) for c in value)
    if kind == "str":
        if not isinstance(value, str):
            raise SceneError(f"{path}: must be a string (got {shown(value)})")
        return value
    if kind == "color":
        if not isinstance(value, str):
            raise SceneError(f"{path}: must be a string, a colour name or #rrggbb (got {shown(value)})")
        return value if not value.strip() else check_color(path, value)  # blank: the palette's
    raise AssertionError(kind)


def _build(cls, data, path: str):
    if not isinstance(data, dict):
        raise SceneError(f"{path or 'scene'}: must be a table (got {shown(data)})")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f"{path}." if path else ""
        allowed = ", ".join(fields).replace("bodies", "body, springs, bodies")  # both scene formats
        raise SceneError(f"{where}{unknown[0]}: unknown key (allowed: {allowed})")
    values = {}
    for name, value in data.items():
        f = fields[name]
        key = f"{path}.{name}" if path else name
        if f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(f.default_factory):
            values[name] = _build(f.default_factory, value, key)
        elif f.metadata.get("kind") == "colliders":
            values[name] = _build_colliders(value, key)
        elif f.metadata.get("kind") == "bodies":
            values[name] = _build_bodies(value, key)
        else:
            values[name] = _check_value(key, value, f.metadata)
    built = cls(**values)
    if cls is Body:
        _check_body(built, data, path)
    return built


def _check_body(body, data, path):
    """The shape's own keys only, and one kind of material."""
    allowed = _SHAPE_KEYS[body.shape]
    for key in data:
        if key not in allowed and key not in _COMMON_BODY_KEYS:
            raise SceneError(f"{path}.{key}: not a key of a {body.shape} body (allowed: "
                             f"{', '.join(allowed + _COMMON_BODY_KEYS)})")
    if body.shape == "box":
        if body.dims is None or not isinstance(body.size, tuple):
            missing = "dims" if body.dims is None else "size"
            raise SceneError(f"{path}.{missing}: a box needs dims = [nx, ny, nz] and size = [Lx, Ly, Lz] (m)")
    elif isinstance(body.size, tuple):
        raise SceneError(f"{path}.size: a {body.shape} body's size is one number in m "
                         f"(got {list(body.size)!r}); [Lx, Ly, Lz] is for shape = \"box\"")
    if body.shape == "sphere" and body.radius is None:
        raise SceneError(f"{path}.radius: a sphere body needs a radius (m)")
    for key in ("size", "radius", "spacing"):
        value = getattr(body, key) if key in data else None
        lengths = value if isinstance(value, tuple) else (value,)
        if value is not None and not all(MIN_LENGTH <= v <= MAX_LENGTH for v in lengths):
            # a body's volume is a length cubed (times a density): it must stay a float64
            what = "lengths" if isinstance(value, tuple) else "a length"
            raise SceneError(f"{path}.{key}: must be {what} between {MIN_LENGTH:g} and {MAX_LENGTH:g} m "
                             f"(got {shown(list(value) if isinstance(value, tuple) else value)})")
    if body.shape == "mesh":
        if not body.file:
            raise SceneError(f"{path}.file: a mesh body needs file = \"<path to an STL, OBJ, PLY, VTK or VTP file>\"")
        if body.spacing is None:
            raise SceneError(f"{path}.spacing: a mesh body needs the lattice spacing in m")
        if "\x00" in body.file:  # no file system takes it; the reader would fail after the work
            raise SceneError(f"{path}.file: must be a file name without a NUL character (got {body.file!r})")
    material = [k for k in ("density", "youngs_modulus", "damping_ratio") if k in data]
    seed = [k for k in ("mass", "springs") if k in data]
    if material and seed:
        raise SceneError(f"{path}.{seed[0]}: give either mass and springs or density, youngs_modulus "
                         f"and damping_ratio (got both {seed[0]} and {material[0]})")
    if body.pinned and max(body.pinned) >= body_particle_bound(body):
        bound = ("n^3 = " if body.shape == "cube" else "") + str(body_particle_bound(body))
        raise SceneError(f"{path}.pinned: particle indices must be < {bound} (got {max(body.pinned)})")


def body_particle_bound(body) -> int:
    """An upper bound of a body's particle count (exact for cube and box)."""
    if body.shape == "cube":
        return body.n ** 3
    if body.shape == "box":
        return body.dims[0] * body.dims[1] * body.dims[2]
    if body.shape == "sphere":
        k = int(body.radius / (body.spacing or body.radius / 4.5) + 1e-9)
        return (2 * k + 1) ** 3
    return 2 ** 62


def _build_bodies(value, path):
    if isinstance(value, dict):
        value = [value]
    if not isinstance(value, (list, tuple)) or not value:
        raise SceneError(f"{path}: must be a non-empty list of body tables ([[bodies]]) (got {shown(value)})")
    bodies = []
    for i, item in enumerate(value):
        bodies.append(_build(Body, item, f"{path}[{i}]"))
    names = [b.name for b in bodies]
    for i, name in enumerate(names):
        if name and name in names[:i]:
            raise SceneError(f"{path}[{i}].name: {name!r} is already the name of bodies[{names.index(name)}] "
                             f"(allowed: a name of its own)")
    return tuple(bodies)


def _legacy_to_bodies(data: dict) -> dict:
    """A scene of the one-cube format ([body] and [springs]) as the [[bodies]] format."""
    if "body" not in data and "springs" not in data:
        return data
    if "bodies" in data:
        raise SceneError("body: give either one [body] (with [springs]) or a list of [[bodies]], not both")
    data = dict(data)
    body = data.pop("body", {})
    springs = data.pop("springs", None)
    if not isinstance(body, dict):
        raise SceneError(f"body: must be a table (got {shown(body)})")
    body = dict(body)
    for key in body:
        if key not in ONE_CUBE_BODY_KEYS:
            raise SceneError(f"body.{key}: unknown key (allowed: {', '.join(ONE_CUBE_BODY_KEYS)})")
    if springs is not None:
        body["springs"] = springs
    data["bodies"] = [body]
    return data


def _build_colliders(value, path):
    if isinstance(value, (str, dict)):
        value = [value]
    if not isinstance(value, (list, tuple)):
        raise SceneError(f"{path}: must be a list of collider tables (got {shown(value)})")
    colliders = []
    for i, item in enumerate(value):
        if isinstance(item, str):
            item = {"type": item}
        key = f"{path}[{i}]"
        if isinstance(item, dict) and "type" not in item:
            raise SceneError(f"{key}.type: missing (allowed: {', '.join(TERRAIN_NAMES)})")
        collider = _build(Collider, item, key)
        allowed = _COLLIDER_KEYS[collider.type]
        for extra in ("point", "normal", "center", "radius"):
            if extra in item and extra not in allowed:
                raise SceneError(f"{key}.{extra}: not a key of a {collider.type} "
                                 f"(allowed: type, {', '.join(allowed)})")
        colliders.append(collider)
    return tuple(colliders)


def scene_from_dict(data: dict) -> Scene:
    """A validated ``Scene`` from nested plain data (as TOML gives); the one-cube format
    (``[body]``, ``[springs]``) is one cube body."""
    if not isinstance(data, dict):
        raise SceneError(f"scene: must be a table (got {shown(data)})")
    try:
        return _build(Scene, _legacy_to_bodies(data), "")
    except SceneError as exc:
        if "bodies" in data or not ("body" in data or "springs" in data):
            raise
        # name the keys as the one-cube file spells them
        text = str(exc).replace("bodies[0].springs", "springs").replace("bodies[0]", "body")
        raise SceneError(text) from None


def _plain(section) -> dict:
    out = {}
    for f in dataclasses.fields(section):
        value = getattr(section, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = _plain(value)
        elif f.name == "colliders":
            out[f.name] = [_plain(c) for c in value]
        elif f.name == "bodies":
            out[f.name] = [_plain(b) for b in value]
        elif value is not None:
            out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def _is_one_cube(scene) -> bool:
    """A scene the one-cube format ([body], [springs]) says exactly."""
    if len(scene.bodies) != 1:
        return False
    body = scene.bodies[0]
    return (body.shape == "cube" and not body.name and body.color is None and not body.uses_material)


def scene_to_dict(scene) -> dict:
    """Nested plain data of a scene (or a section), leaving out unset (None) values.  A scene
    of one plain cube is written in the one-cube format ([body], [springs]) it may have been
    read from; others as a list of bodies, each without its shape's defaults of other shapes."""
    if not isinstance(scene, Scene):
        return _plain(scene)
    out = _plain(scene)
    bodies = out.pop("bodies")
    body_out = []
    for spec, plain in zip(scene.bodies, bodies):
        keep = _SHAPE_KEYS[spec.shape] + _COMMON_BODY_KEYS
        plain = {k: v for k, v in plain.items() if k in keep}
        if spec.uses_material:
            plain.pop("springs", None)
        if spec.shape == "mesh" and spec.scale == 1.0:
            plain.pop("scale", None)
        if not plain.get("name"):
            plain.pop("name", None)
        body_out.append(plain)
    if out["body_contact"].get("self_contact") is True:  # the default: files stay as before
        out["body_contact"].pop("self_contact")
    if not out["body_contact"]:  # unset (None) values are left out; a 0 is a value
        out.pop("body_contact")
    items = list(out.items())
    if _is_one_cube(scene):
        body = dict(body_out[0])
        springs = body.pop("springs")
        body.pop("shape")
        body.pop("name", None)
        # one-cube files list body before springs, where ``bodies`` stood
        result = {}
        for key, value in items:
            result[key] = value
            if key == "title":
                result["body"] = body
                result["springs"] = springs
        return result
    result = {}
    for key, value in items:
        result[key] = value
        if key == "title":
            result["bodies"] = body_out
    return result


# --- TOML --------------------------------------------------------------------------------
def load_scene(path) -> Scene:
    """Read and validate a scene TOML file."""
    path = Path(path)
    data = read_toml(path, "scene file", MAX_SCENE_BYTES)
    try:
        scene = scene_from_dict(data)
    except SceneError as exc:
        raise SceneError(f"{path.name}: {exc}") from None
    return _resolve_files(scene, path.resolve().parent)


def _resolve_files(scene: Scene, folder: Path) -> Scene:
    """Mesh files named relative to the scene file, as absolute paths: the folders resolved,
    the file's own name kept (a link to /dev/zero is then named as the scene names it)."""
    bodies = tuple(dataclasses.replace(b, file=str((folder / b.file).parent.resolve() / Path(b.file).name))
                   if b.file and not Path(b.file).is_absolute() else b for b in scene.bodies)
    return scene.replace(bodies=bodies) if bodies != scene.bodies else scene


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        # JSON's string escapes (\\n, \\", \\uXXXX, ...) are all valid TOML basic-string escapes
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(value)


def scene_to_toml(scene: Scene) -> str:
    """TOML text that ``load_scene`` reads back to an equal scene."""
    data = scene_to_dict(scene)
    lines = []
    if data["title"]:
        lines.append(f"title = {_toml_value(data['title'])}")
    if not data["colliders"]:
        lines.append("colliders = []")

    def table(name, values):
        simple = {k: v for k, v in values.items() if not isinstance(v, dict)}
        nested = {k: v for k, v in values.items() if isinstance(v, dict)}
        if simple or not nested:
            lines.append("")
            lines.append(f"[{name}]")
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in simple.items())
        for k, v in nested.items():
            table(f"{name}.{k}", v)

    for key, value in data.items():
        if isinstance(value, dict):
            table(key, value)
    for body in data.get("bodies", ()):
        lines.append("")
        lines.append("[[bodies]]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in body.items() if not isinstance(v, dict))
        for kind, params in body.get("springs", {}).items():
            lines.append(f"[bodies.springs.{kind}]")
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in params.items())
    for collider in data["colliders"]:
        lines.append("")
        lines.append("[[colliders]]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in collider.items())
    return "\n".join(lines).lstrip("\n") + "\n"


def save_scene(scene: Scene, path) -> None:
    from ..fileio import write_text_atomic  # standard library only: no layer is crossed

    write_text_atomic(path, scene_to_toml(scene))  # a failed write leaves the old file whole


# --- presets -----------------------------------------------------------------------------
def preset_dir() -> Path:
    """Where the preset scenes live: inside the installed package, else the source tree."""
    packaged = Path(__file__).resolve().parent.parent / "presets"
    if packaged.is_dir():
        return packaged
    return Path(__file__).resolve().parents[2] / "assets" / "scenes"


def preset_names() -> tuple:
    return tuple(sorted(p.stem for p in preset_dir().glob("*.toml")))


def load_preset(name: str) -> Scene:
    names = preset_names()
    if name not in names:
        raise SceneError(f"preset: must be one of {', '.join(names)} (got {name!r})")
    return load_scene(preset_dir() / f"{name}.toml")
