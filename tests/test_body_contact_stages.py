"""Body-on-body resting contact in every stage of the explicit methods (``body_contact_stages``).

Inside-ness is judged independently of the solver (winding numbers, ``contact_scenes``); the
stage solve is checked against the complementarity conditions it must meet, and the whole
step against momentum conservation and a stack that must come to rest.
"""
from __future__ import annotations

import tomllib

import numpy as np
import pytest

from contact_scenes import EMPTY_SPACE, TOLERANCE, cube, deepest_particle_inside, scene_of
from core_helpers import EXPLICIT
from softbody_app.core import Simulation, build_model, scene_from_dict
from softbody_app.core.body_contact_stages import SKIN_FRACTION
from softbody_app.core.contact import constrain_accelerations

G = 9.81  # m/s^2, the default gravity's magnitude


def kinetic_energy(model, v) -> float:
    return 0.5 * float(np.sum(model.mass[:, None] * v * v))


def contact_forces(stages, num_particles) -> np.ndarray:
    """(N, 3) N: the force each particle received from the rows of the last stage solved."""
    k = stages.rows
    per_row = (stages._force_n[:k, None] * stages._normal[:k] + stages._force_t[:k])
    forces = np.zeros((num_particles, 3))
    for corner in range(4):
        np.add.at(forces, stages._ids[:k, corner], stages._coef[:k, corner, None] * per_row)
    return forces


# --- a stack comes to rest ----------------------------------------------------------------
@pytest.mark.parametrize("name,dt", EXPLICIT)
def test_firm_three_stack_comes_to_rest_without_sinking(name, dt):
    """Three firm cubes (restitution 0) dropped 5 mm onto each other settle: kinetic energy
    below 1e-4 J over the last half second of 4 s, no particle inside another body at any
    saved frame, and at the end the rows carry the weight of the cubes above each one."""
    scene = scene_of("stack-3", name, dt)
    model = build_model(scene)
    sim = Simulation(model, name, dt)
    stages = sim.integrator.body_stages
    frame = int(round(0.05 / dt))
    steps = int(round(4.0 / dt))
    deepest, late = 0.0, 0.0
    for step in range(1, steps + 1):
        sim.step(1)
        if step % frame == 0:
            deepest = max(deepest, deepest_particle_inside(model, sim.state.x))
        if step > steps - int(round(0.5 / dt)):
            late = max(late, kinetic_energy(model, sim.state.v))
    assert deepest <= TOLERANCE, f"a particle {deepest * 1e3:.2f} mm inside another body"
    assert late < 1e-4, f"kinetic energy {late:.2e} J in the last 0.5 s"
    # resting: the end-of-step impacts have nothing left to do, the stage rows hold the stack
    sim.step(1)
    assert sim.integrator.body_contact.contacts == 0
    forces = contact_forces(stages, model.num_particles)
    cube_mass = float(model.mass[model.body == 0].sum())
    # the bottom cube is pressed down by the two above; the middle one held up by two
    # cubes' weight and pressed down by one; the top one held up
    for body, weights in ((0, -2.0), (1, 1.0), (2, 1.0)):
        lift = forces[model.body == body, 1].sum()
        assert lift == pytest.approx(weights * cube_mass * G, abs=0.01 * cube_mass * G)


def test_middle_cube_is_held_up_by_the_one_below_and_pressed_by_the_one_above():
    """Each interface of a resting stack carries the weight above it (within 1 %)."""
    dt = 0.002
    model = build_model(scene_of("stack-3", "rk4", dt))
    sim = Simulation(model, "rk4", dt)
    sim.step(int(round(3.0 / dt)))
    stages = sim.integrator.body_stages
    sim.step(1)
    k = stages.rows
    per_row = stages._force_n[:k, None] * stages._normal[:k] + stages._force_t[:k]
    body = model.body
    point_body = body[stages._ids[:k, 0]]
    face_body = body[stages._ids[:k, 1]]
    cube_mass = float(model.mass[body == 0].sum())
    for lower, upper, carried in ((0, 1, 2), (1, 2, 1)):
        # the force on the upper cube across this interface, from both kinds of rows
        on_upper = (per_row[(point_body == upper) & (face_body == lower), 1].sum()
                    - per_row[(point_body == lower) & (face_body == upper), 1].sum())
        assert on_upper == pytest.approx(carried * cube_mass * G, rel=0.01)


# --- one stage's solve ----------------------------------------------------------------------
def test_stage_solve_meets_the_complementarity_conditions():
    """On a settled stack, the solved rows: relative normal acceleration at least the bound
    (within a slop), a normal force only where it is met with equality, friction inside the
    cone and in the tangent plane, and the forces equal and opposite (total zero)."""
    dt = 0.001
    model = build_model(scene_of("stack-3", "midpoint", dt))
    sim = Simulation(model, "midpoint", dt)
    sim.step(2000)
    stages = sim.integrator.body_stages
    x, v = sim.state.x, sim.state.v
    assert stages.begin_step(x, v, dt) > 0
    a = sim.integrator.accel(x, v)
    constrain_accelerations(model, x, v, a, x, dt)
    free = a.copy()
    stages.constrain(x, v, a, dt)
    # the friction sweeps may end at their bound; what is left must not move a row by more
    # than its skin within the step
    assert stages.residual <= SKIN_FRACTION * TOLERANCE
    k = stages.rows
    relative = np.einsum("kj,kjd->kd", stages._coef[:k], a[stages._ids[:k]])
    gap_rate = np.einsum("kd,kd->k", relative, stages._normal[:k]) - stages._lowest[:k]
    # m/s^2: what would move a row by its skin within the step (the friction sweeps, between
    # the normal ones, disturb the normal rows a little)
    skin_rate = SKIN_FRACTION * TOLERANCE / dt ** 2
    fn = stages._force_n[:k]
    assert fn.min() >= 0.0 and fn.sum() > 0.0
    assert gap_rate.min() >= -0.1 * skin_rate  # no row approaches faster than its bound
    # complementarity: a row pushes (w fn, m/s^2) only where its bound holds with equality
    assert np.abs(np.minimum(gap_rate, stages._weight[:k] * fn)).max() <= skin_rate
    friction = np.linalg.norm(stages._force_t[:k], axis=1)
    assert np.all(friction <= model.body_contact.friction * fn * (1 + 1e-12) + 1e-12)
    assert np.all(np.abs(np.einsum("kd,kd->k", stages._force_t[:k], stages._normal[:k]))
                  <= 1e-9 * (1.0 + friction))
    change = model.mass[:, None] * (a - free)
    assert np.abs(change.sum(axis=0)).max() <= 1e-9 * np.abs(change).sum()


# --- momentum -------------------------------------------------------------------------------
PRESSED = EMPTY_SPACE + cube((-0.5, 0.0, 0.0), n=4, size=1.0, velocity=(0.3, 0.0, 0.2),
                             stiffness=2.0e4) \
    + cube((0.5 + 1e-4, 0.0, 0.0), n=4, size=1.0, velocity=(-0.3, 0.0, -0.2), rotation=7.0,
           axis=(1.0, 0.0, 0.0), stiffness=2.0e4) + """
[body_contact]
restitution = 0.0
friction = 0.3
"""


@pytest.mark.parametrize("name,dt", EXPLICIT)
def test_pair_pressed_together_in_empty_space_keeps_its_momentum(name, dt):
    """Two cubes pressed face to face and sliding across each other, no gravity: the stage
    rows push and rub (normal and friction forces), and total momentum stays at its start
    to 1e-9 of sum m|v|."""
    model = build_model(scene_from_dict(tomllib.loads(PRESSED)))
    sim = Simulation(model, name, dt)
    stages = sim.integrator.body_stages
    p0 = (model.mass[:, None] * sim.state.v).sum(axis=0)
    scale = float((model.mass * np.linalg.norm(sim.state.v, axis=1)).sum())
    pushed = rubbed = 0
    for _ in range(int(round(0.3 / dt))):
        sim.step(1)
        pushed += int(np.any(stages.normal_forces > 0.0))
        rubbed += int(np.any(np.linalg.norm(stages._force_t[:stages.rows], axis=1) > 0.0))
        p = (model.mass[:, None] * sim.state.v).sum(axis=0)
        assert np.abs(p - p0).max() <= 1e-9 * scale
    assert pushed > 10 and rubbed > 10  # the rows did act, not only the impacts
