"""The hard body-contact scenes, and inside-ness checks written independently of the solver.

A particle of one body is inside another when its generalised winding number about that
body's deformed closed surface exceeds 1/2; an edge of one body's surface is inside another
when a point along it is (so an edge that crosses a body with both ends outside counts);
depth is the exact distance of the deepest such point to that surface.  Only
``body_helpers`` (numpy) is used: no contact code.

The scenes are the table of the body-contact issue, as scene-file text:
``SCENES[name]`` -> TOML; ``scene_of(name, integrator, dt)`` -> a Scene.
"""
from __future__ import annotations

import tomllib

import numpy as np

from body_helpers import distance_to_triangles, winding_numbers
from softbody_app.core import scene_from_dict

#: m: the contact tolerance ([contact] tolerance, default), the depth the issue allows
TOLERANCE = 0.01
#: sample points along each surface edge for the edge check (its ends excluded)
EDGE_SAMPLES = 7
_CHUNK = 256  # points per winding-number batch (memory: CHUNK x triangles x 3)

PLANE = """
[[colliders]]
type = "plane"
"""
EMPTY_SPACE = """
colliders = []
[world]
gravity = [0.0, 0.0, 0.0]
"""


def _springs(stiffness: float, damping: float) -> str:
    return "".join(f"""
[bodies.springs.{kind}]
stiffness = {stiffness}
damping = {damping}
""" for kind in ("structural", "shear", "bending"))


def cube(center, n=4, size=4.0, velocity=(0.0, 0.0, 0.0), rotation=0.0, axis=(0.0, 1.0, 0.0),
         stiffness=2000.0, damping=60.0) -> str:
    """A [[bodies]] cube of n^3 particles, edge ``size`` m, 1 kg per particle."""
    return f"""
[[bodies]]
shape = "cube"
n = {n}
size = {size}
mass = 1.0
center = {list(map(float, center))}
velocity = {list(map(float, velocity))}
rotation = {rotation}
rotation_axis = {list(map(float, axis))}
""" + _springs(stiffness, damping)


def box(center, dims, size, velocity=(0.0, 0.0, 0.0), rotation=0.0, axis=(0.0, 1.0, 0.0),
        stiffness=2000.0, damping=60.0) -> str:
    """A [[bodies]] box of dims particles spanning ``size`` (m, x y z), 1 kg per particle."""
    return f"""
[[bodies]]
shape = "box"
dims = {list(map(int, dims))}
size = {list(map(float, size))}
mass = 1.0
center = {list(map(float, center))}
velocity = {list(map(float, velocity))}
rotation = {rotation}
rotation_axis = {list(map(float, axis))}
""" + _springs(stiffness, damping)


def _contact(restitution=0.5, friction=0.3) -> str:
    return f"""
[body_contact]
restitution = {restitution}
friction = {friction}
"""


def _stack(count: int) -> str:
    """``count`` firm 1 m cubes (K = 2e4 N/m) stacked 5 mm apart on the plane."""
    return PLANE + "".join(
        cube((0.0, -1.0 + 0.5 + 1.005 * k + 0.005, 0.0), n=4, size=1.0, stiffness=2.0e4,
             damping=60.0, rotation=7.0 * k) for k in range(count)) + _contact(0.0)


SCENES = {
    # two long thin boxes turned 45 degrees about their long axes, crosswise: ridge on ridge
    "crossing-boxes": PLANE
    + box((0.0, -1.0 + 0.3, 0.0), (12, 3, 3), (4.0, 0.4, 0.4), rotation=45.0, axis=(1, 0, 0))
    + box((0.0, 0.6, 0.0), (3, 3, 12), (0.4, 0.4, 4.0), rotation=45.0, axis=(0, 0, 1))
    + _contact(),
    # a cube turned 45 degrees about z (an edge down) dropped on a wide flat box
    "edge-on-face": PLANE
    + box((0.0, -1.0 + 0.25, 0.0), (10, 3, 10), (4.0, 0.5, 4.0))
    + cube((0.0, 1.5, 0.0), n=4, size=1.0, rotation=45.0, axis=(0, 0, 1))
    + _contact(),
    "stack-3": _stack(3),
    "stack-5": _stack(5),
    # two reference n = 10 cubes head on in empty space
    "head-on-20": EMPTY_SPACE
    + cube((-2.1, 0.0, 0.0), n=10, velocity=(10.0, 0.0, 0.0))
    + cube((2.1, 0.0, 0.0), n=10, velocity=(-10.0, 0.0, 0.0)) + _contact(),
    "head-on-50": EMPTY_SPACE
    + cube((-2.1, 0.0, 0.0), n=10, velocity=(25.0, 0.0, 0.0))
    + cube((2.1, 0.0, 0.0), n=10, velocity=(-25.0, 0.0, 0.0)) + _contact(),
    # a 1 m cube at 20 m/s onto a free plate 2 cm thick (two lattice cells)
    "plate-20": EMPTY_SPACE
    + box((0.0, 0.0, 0.0), (8, 3, 8), (3.0, 0.02, 3.0))
    + cube((0.0, 0.7, 0.0), n=4, size=1.0, velocity=(0.0, -20.0, 0.0)) + _contact(),
}


def scene_of(name: str, integrator: str = "explicit-euler", dt: float | None = None,
             duration: float | None = None):
    """The Scene of ``SCENES[name]`` with the given solver settings."""
    solver = f'\n[solver]\nintegrator = "{integrator}"\n'
    if dt is not None:
        solver += f"dt = {dt}\n"
    if duration is not None:
        solver += f"duration = {duration}\n"
    return scene_from_dict(tomllib.loads(SCENES[name] + solver))


def surface_edges(triangles: np.ndarray) -> np.ndarray:
    """(E, 2) the unique edges of a triangle list."""
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.unique(np.sort(edges, axis=1), axis=0)


def _deepest(points, x, triangles) -> float:
    """Deepest (m) of the points inside the closed surface (x, triangles); 0 if none."""
    lo = x[np.unique(triangles)].min(axis=0)
    hi = x[np.unique(triangles)].max(axis=0)
    points = points[np.all((points >= lo) & (points <= hi), axis=1)]  # outside the box: outside
    deepest = 0.0
    for start in range(0, len(points), _CHUNK):
        chunk = points[start:start + _CHUNK]
        inside = winding_numbers(chunk, x, triangles) > 0.5
        if inside.any():
            deepest = max(deepest, float(distance_to_triangles(chunk[inside], x, triangles).max()))
    return deepest


def deepest_particle_inside(model, x) -> float:
    """Deepest (m) any particle of one body lies inside another body."""
    deepest = 0.0
    for body in range(len(model.bodies)):
        triangles = model.surface_triangles[model.triangle_body == body]
        deepest = max(deepest, _deepest(x[model.body != body], x, triangles))
    return deepest


def deepest_edge_inside(model, x) -> float:
    """Deepest (m) any point along a surface edge of one body lies inside another body."""
    s = np.arange(1, EDGE_SAMPLES + 1) / (EDGE_SAMPLES + 1)
    deepest = 0.0
    for body in range(len(model.bodies)):
        triangles = model.surface_triangles[model.triangle_body == body]
        others = surface_edges(model.surface_triangles[model.triangle_body != body])
        a, b = x[others[:, 0]], x[others[:, 1]]
        points = (a[:, None] + s[None, :, None] * (b - a)[:, None]).reshape(-1, 3)
        deepest = max(deepest, _deepest(points, x, triangles))
    return deepest


def deepest_inside(model, x) -> float:
    """The deeper of the particle and the edge checks (m)."""
    return max(deepest_particle_inside(model, x), deepest_edge_inside(model, x))
