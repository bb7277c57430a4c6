"""The scaling section's scenes of several bodies: ms per step of the two-cube stack (and a
mesh body, where its preset exists) beside one cube of the same lattice.

Each scene is placed at rest a few mm above its support, as the cube rows are, so that every
integrator is timed with the bodies in contact (with the plane and with each other), not in
free flight.  The ratio to one cube of the same n is the issue's cost bound for body contact:
two cubes in contact cost at most 2.5 times one cube per step.
"""
from __future__ import annotations

from ..core import build_model, load_preset, preset_names
from ..core.simulation import implicit_options
from .scaling import peak_memory, time_steps

#: m between the plane and the lower cube, and between the two cubes, at t = 0
GAP = 0.005
PLANE_Y = -1.0  #: the plane preset's plane


def two_cubes_scene(n: int):
    """The two-cubes preset, both cubes of n^3 particles, flat and at rest: the lower 5 mm
    above the plane, the upper 5 mm above the lower, centred on it."""
    scene = load_preset("two-cubes")
    lower, upper = scene.bodies[0], scene.bodies[1]
    y0 = PLANE_Y + GAP + lower.size / 2
    y1 = y0 + lower.size / 2 + GAP + upper.size / 2
    values = {}
    for i, y in ((0, y0), (1, y1)):
        values.update({f"bodies.{i}.n": n, f"bodies.{i}.center": [0.0, y, 0.0],
                       f"bodies.{i}.rotation": 0.0, f"bodies.{i}.velocity": [0.0, 0.0, 0.0],
                       f"bodies.{i}.angular_velocity": [0.0, 0.0, 0.0]})
    return scene.with_values(values)


#: the preset with a mesh body (issue 22's shipped mesh), timed where it exists
MESH_PRESET = "gummy-star"
#: m: the mesh row's lattice spacing.  The preset's 0.2 m (870 particles) puts explicit
#: Euler's limit at 0.58 ms, below the section's 1 ms; 0.3 m (about 260) keeps it above
MESH_SPACING = 0.3


def mesh_scene():
    """The mesh preset's body lying flat (face down) and at rest 5 mm above the plane, at
    MESH_SPACING; None where the preset is not shipped."""
    if MESH_PRESET not in preset_names():
        return None
    from .. import meshes  # noqa: F401  installs the mesh reader the model builder needs

    flat = {"bodies.0.spacing": MESH_SPACING, "bodies.0.rotation": 90.0,
            "bodies.0.rotation_axis": [1.0, 0.0, 0.0], "bodies.0.velocity": [0.0, 0.0, 0.0],
            "bodies.0.angular_velocity": [0.0, 0.0, 0.0]}
    scene = load_preset(MESH_PRESET).with_values(flat)
    lowest = build_model(scene).rest_positions[:, 1].min()
    cx, cy, cz = scene.bodies[0].center
    return scene.with_values({"bodies.0.center": [cx, cy + (PLANE_Y + GAP - lowest), cz]})


def scene_cases(config):
    """(label, cube n or None, scene) of each scene timed."""
    cases = [(f"two-cubes, n={config.scaling_bodies_n}", config.scaling_bodies_n,
              two_cubes_scene(config.scaling_bodies_n))]
    mesh = mesh_scene()
    if mesh is not None:
        cases.append((f"{MESH_PRESET}, spacing {MESH_SPACING:g} m", None, mesh))
    return cases


def run_scene_scaling(config, integrators, progress, cube_rows) -> list[dict]:
    """One row per (scene, integrator); ``ratio_to_one_cube``: ms per step over the cube row
    of the same n and integrator (None where that row was not timed)."""
    rows = []
    for label, n, scene in scene_cases(config):
        model = build_model(scene)
        options = implicit_options(scene.solver)
        for name in integrators:
            progress.show(f"scaling: {label} ({model.num_particles} particles) {name}")
            t = time_steps(model, name, options, config.scaling_seconds)
            one = next((r for r in cube_rows if r["n"] == n and r["integrator"] == name), None)
            rows.append({"scene": label, "bodies": len(scene.bodies), "particles": model.num_particles,
                         "springs": model.num_springs, "integrator": name,
                         "ms_per_step": t["ms_per_step"], "steps_timed": t["steps_timed"],
                         "peak_memory_mb": peak_memory(scene, name, options),
                         "ratio_to_one_cube": (t["ms_per_step"] / one["ms_per_step"]
                                               if one and one["ms_per_step"] > 0 else None)})
            progress.advance()
    return rows


def scene_task_count(config, integrators) -> int:
    return (1 + (MESH_PRESET in preset_names())) * len(integrators)
