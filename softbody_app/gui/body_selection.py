"""Which body the panels edit, and the scene keys that edit it (Qt-free, no physics).

The material and scene panels speak of "the body" with keys relative to it (``mass``,
``springs.shear.stiffness``, ``n``, ``center``); ``body_keys`` turns them into the scene's
keys for the selected body: ``bodies.<i>.<key>`` in a scene of several bodies, and the old
``body.<key>`` / ``springs.<...>`` in a scene of one (which ``Scene.with_values`` has always
taken, so that one-body scenes change exactly as before).
"""
from __future__ import annotations

import math

import numpy as np

#: shapes whose lattice is set by a particle count per edge (``n``) rather than a spacing
EDGE_COUNT_SHAPES = ("cube",)


def scene_bodies(scene) -> tuple:
    """The scene's body specs in order (a one-body scene of old: its one body)."""
    bodies = getattr(scene, "bodies", None)
    return tuple(bodies) if bodies else (scene.body,)


def body_names(scene) -> list[str]:
    """A label per body for the body list: its name, else its shape and index."""
    names = []
    for i, spec in enumerate(scene_bodies(scene)):
        name = getattr(spec, "name", "") or ""
        shape = getattr(spec, "shape", "cube")
        names.append(f"{i}: {name} ({shape})" if name else f"{i}: {shape}")
    return names


def body_keys(scene, index: int, values: dict) -> dict:
    """Scene keys for body ``index`` from body-relative ``values`` (see the module doc)."""
    several = len(scene_bodies(scene)) > 1
    out = {}
    for key, value in values.items():
        if several or index != 0:
            out[f"bodies.{index}.{key}"] = value
        elif key.startswith("springs."):
            out[key] = value
        else:
            out[f"body.{key}"] = value
    return out


def uses_material(spec) -> bool:
    """True for a body whose particles' mass and springs' K, D derive from a material
    (density, Young's modulus, damping ratio) and the lattice spacing."""
    return bool(getattr(spec, "uses_material", False))


def material_values(spec) -> tuple[float, float, float]:
    """(density kg/m^3, Young's modulus Pa, damping ratio) a material body is built with:
    its own, or the reference jelly's where it leaves one unset (as ``core.bodies``)."""
    from ..core import bodies

    return (spec.density if spec.density is not None else bodies.REFERENCE_DENSITY,
            spec.youngs_modulus if spec.youngs_modulus is not None else bodies.REFERENCE_YOUNGS_MODULUS,
            spec.damping_ratio if spec.damping_ratio is not None else bodies.REFERENCE_DAMPING_RATIO)


def mesh_extent(info) -> float:
    """m: a mesh body's longest extent along its own lattice axes (its drawn surface at rest)."""
    local = np.asarray(info.embedding.vertices) @ np.asarray(info.rotation)  # into the body frame
    return float(np.ptp(local, axis=0).max())


def particles_per_edge(spec, info=None) -> int:
    """The count the particles-per-edge box shows for a body: a cube's n; a box's largest
    count; a sphere's 2k + 1 lattice points on the line through its centre (k = floor(r / h));
    a mesh's lattice spacings across its longest extent, plus one.  For the sphere and the
    mesh these are the lattice's, set by the spacing, whichever of its points the builder
    keeps."""
    shape = getattr(spec, "shape", "cube")
    if shape in EDGE_COUNT_SHAPES or info is None:
        return int(getattr(spec, "n", None) or 0)
    if shape == "box":
        return int(max(spec.dims))
    if shape == "sphere":  # the lattice line through the centre: k = floor(r / h) each way
        spacing = spec.spacing or float(np.max(info.spacing))
        return 2 * int(math.floor(spec.radius / spacing + 1e-9)) + 1
    if shape == "mesh" and info.embedding is not None:
        return int(round(mesh_extent(info) / float(spec.spacing))) + 1
    lattice = np.asarray(info.lattice)
    if lattice.size == 0:
        return 0
    return int(np.ptp(lattice, axis=0).max()) + 1


def refine_values(spec, info, n: int) -> dict:
    """Body-relative values that give a body ``n`` particles along its longest edge.

    A cube takes ``n`` itself; a box scales its counts; a sphere the spacing r / k that puts
    2k + 1 points across it (an odd count: an even ``n`` steps on to the next odd one away
    from the present count); a mesh the spacing extent / (n - 1).  For a body of material
    (density, Young's modulus) the builder keeps its mass and stiffness, so this refines
    the same jelly.
    """
    shape = getattr(spec, "shape", "cube")
    if shape in EDGE_COUNT_SHAPES or info is None:
        return {"n": int(n)}
    n = max(int(n), 2)
    if shape == "box":  # keep the box's proportions: scale its particle counts
        dims = np.asarray(spec.dims, dtype=float)
        return {"dims": [max(2, int(round(d * n / dims.max()))) for d in dims]}
    if shape == "sphere":
        # 2k + 1 points across (k = floor(r / h)): an even count rounds away from the
        # present one, so that the box's arrows always step to a finer or coarser ball
        now = particles_per_edge(spec, info)
        half = (n - 1) / 2
        k = max(1, math.ceil(half) if n > now else math.floor(half))
        return {"spacing": float(spec.radius) / k}
    return {"spacing": float(f"{mesh_extent(info) / (n - 1):.6g}")}
