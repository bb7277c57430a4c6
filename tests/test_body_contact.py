"""Body-on-body contact of the explicit methods (issue 22): physics, for each explicit integrator.

Inside-ness is measured independently of the contact code: a particle of one body is inside
another when its generalised winding number about that body's closed surface (its deformed
surface triangles, ``body_helpers.winding_numbers``) exceeds 1/2, and its depth is its exact
distance to that surface.
"""
from __future__ import annotations

import tomllib

import numpy as np
import pytest

from body_helpers import distance_to_triangles, winding_numbers
from core_helpers import EXPLICIT
from softbody_app.core import Simulation, build_model, scene_from_dict
from softbody_app.core import body_contact
from softbody_app.core.explicit import RK4, ExplicitEuler, Midpoint
from softbody_app.core.contact import constrain_accelerations, resolve_contacts

SIZE = 4.0          # m, the default cube's edge
PLANE_TOP = -1.0    # m, the reference plane
TOLERANCE = 0.01    # m, the scene's contact tolerance

ON_THE_PLANE = """
[[colliders]]
type = "plane"
"""
#: no gravity, no colliders, no friction (dampers: ``UNDAMPED``)
EMPTY_SPACE = """
colliders = []
[world]
gravity = [0.0, 0.0, 0.0]
[contact]
friction = 0.0
"""
UNDAMPED = """
[bodies.springs]
structural.damping = 0.0
shear.damping = 0.0
bending.damping = 0.0
"""


def cube(center, velocity=(0.0, 0.0, 0.0), rotation=0.0, n=4, extra=""):
    """A [[bodies]] table: an n^3 cube of the default jelly (edge 4 m, 1 kg per particle)."""
    return f"""
[[bodies]]
shape = "cube"
n = {n}
size = {SIZE}
center = {list(center)}
velocity = {list(velocity)}
rotation = {rotation}
{extra}"""


def model_of(world, *bodies):
    """The model of a scene file's text: the world's tables, then the bodies."""
    return build_model(scene_from_dict(tomllib.loads(world + "".join(bodies))))


def deepest_inside(model, x) -> float:
    """Deepest (m) any particle of one body lies inside another body's closed surface."""
    deepest = 0.0
    for body in range(len(model.bodies)):
        triangles = model.surface_triangles[model.triangle_body == body]
        others = np.flatnonzero(model.body != body)
        inside = winding_numbers(x[others], x, triangles) > 0.5
        if inside.any():
            deepest = max(deepest, distance_to_triangles(x[others[inside]], x, triangles).max())
    return deepest


def body_slice(model, i):
    return slice(model.bodies[i].start, model.bodies[i].stop)


def kinetic_energy(model, v) -> float:
    return 0.5 * float(np.sum(model.mass[:, None] * v * v))


# --- non-penetration ----------------------------------------------------------------------
IMPACTS = {
    # a cube thrown down at 50 m/s onto a cube resting on the plane
    "drop-50": (ON_THE_PLANE, cube((0.0, PLANE_TOP + SIZE / 2, 0.0)),
                cube((0.3, PLANE_TOP + 1.5 * SIZE + 0.3, -0.2), (0.0, -50.0, 0.0))),
    # corner first, tilted 40 degrees, at 50 m/s
    "corner-50": (ON_THE_PLANE, cube((0.0, PLANE_TOP + SIZE / 2, 0.0)),
                  cube((0.4, PLANE_TOP + 2.0 * SIZE + 0.5, 0.1), (0.0, -50.0, 0.0), rotation=40.0)),
    # head on in empty space, 25 m/s each (50 m/s closing), lattices aligned face to face
    "head-on-50": (EMPTY_SPACE, cube((-SIZE / 2 - 0.1, 0.0, 0.0), (25.0, 0.0, 0.0), extra=UNDAMPED),
                   cube((SIZE / 2 + 0.1, 0.0, 0.0), (-25.0, 0.0, 0.0), extra=UNDAMPED)),
}


@pytest.mark.parametrize("name,dt", EXPLICIT)
@pytest.mark.parametrize("impact", sorted(IMPACTS))
def test_no_particle_ends_a_step_inside_another_body(name, dt, impact):
    model = model_of(*IMPACTS[impact])
    sim = Simulation(model, name, dt)
    deepest, contacts = 0.0, 0
    for _ in range(int(round(0.25 / dt))):
        sim.step(1)
        contacts += sim.integrator.body_contact.contacts
        deepest = max(deepest, deepest_inside(model, sim.state.x))
    assert contacts > 0  # they did meet
    assert deepest <= TOLERANCE, f"{impact}: a particle ended {deepest * 1e3:.2f} mm inside"


# --- momentum -----------------------------------------------------------------------------
#: without dampers explicit Euler amplifies every spring mode, by (1 + (omega dt)^2)^(1/2) a
#: step: at 1 ms the cubes' fastest mode grows e^12 in the 1.5 s (it diverged), at 0.1 ms e^1.2
UNDAMPED_DT = (("explicit-euler", 1e-4), ("midpoint", 0.001), ("rk4", 0.002))


@pytest.mark.parametrize("name,dt", UNDAMPED_DT)
def test_free_collision_conserves_momentum_and_bounces_apart(name, dt):
    """Two cubes meet off-centre in empty space: total momentum to 1e-9, and they part."""
    model = model_of(EMPTY_SPACE,
                     cube((-SIZE / 2 - 0.2, 0.0, 0.0), (6.0, 0.0, 0.0), extra=UNDAMPED),
                     cube((SIZE / 2 + 0.2, 1.5, 0.5), (-2.0, 0.0, 0.0), rotation=15.0,
                          extra=UNDAMPED))
    sim = Simulation(model, name, dt)
    m = model.mass[:, None]
    momentum0 = (m * sim.state.v).sum(axis=0)
    scale = float((m * np.abs(sim.state.v)).sum())
    A, B = body_slice(model, 0), body_slice(model, 1)

    def gap_velocity(state):
        """Closing speed of the centres along the line between them (> 0: approaching)."""
        d = state.x[B].mean(axis=0) - state.x[A].mean(axis=0)
        return -float(np.dot(state.v[B].mean(axis=0) - state.v[A].mean(axis=0), d / np.linalg.norm(d)))

    approach = gap_velocity(sim.state)
    worst, contacts = 0.0, 0
    for _ in range(int(round(1.5 / dt))):
        sim.step(1)
        contacts += sim.integrator.body_contact.contacts
        worst = max(worst, float(np.abs((m * sim.state.v).sum(axis=0) - momentum0).max()))
    assert contacts > 0
    assert worst <= 1e-9 * scale
    parting = -gap_velocity(sim.state)
    assert parting > 0.2 * approach, (approach, parting)  # they bounced, not stuck or passed
    assert sim.integrator.body_contact.contacts == 0  # and are apart at the end
    assert deepest_inside(model, sim.state.x) <= TOLERANCE


# --- stacking -----------------------------------------------------------------------------
@pytest.mark.parametrize("name,dt", EXPLICIT)
@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.5, 0.3)], ids=["aligned", "offset"])
def test_cube_dropped_on_a_resting_cube_comes_to_rest_stacked(name, dt, offset):
    model = model_of(ON_THE_PLANE, cube((0.0, PLANE_TOP + SIZE / 2 + 0.01, 0.0)),
                     cube((offset[0], PLANE_TOP + 1.5 * SIZE + 1.0, offset[1])))
    sim = Simulation(model, name, dt)
    landing, deepest = 0.0, 0.0
    for step in range(int(round(8.0 / dt))):
        sim.step(1)
        if step % 10 == 0:
            landing = max(landing, kinetic_energy(model, sim.state.v))
            deepest = max(deepest, deepest_inside(model, sim.state.x))
    x, v = sim.state.x, sim.state.v
    low, high = body_slice(model, 0), body_slice(model, 1)
    assert kinetic_energy(model, v) < 1e-4 * landing
    # the top cube rests on the bottom one: its centre an edge (less the sag) above it
    rise = x[high, 1].mean() - x[low, 1].mean()
    assert 0.95 * SIZE < rise < SIZE + TOLERANCE
    assert abs(x[high, 0].mean() - offset[0]) < 0.25 and abs(x[high, 2].mean() - offset[1]) < 0.25
    assert deepest <= TOLERANCE
    assert x[low, 1].min() >= PLANE_TOP - 1e-9


# --- one body: the issue-20 step, untouched ----------------------------------------------
def issue20_step(method, model, state, dt):
    """The explicit methods' step as it was before body contact (issue 20), composed here."""
    accel = method.accel

    def slope(x, v):
        a = accel(x, v)
        constrain_accelerations(model, x, v, a, state.x, dt)
        return a

    x0, v0 = state.x, state.v
    if isinstance(method, ExplicitEuler):
        x, v = x0 + dt * v0, v0 + dt * slope(x0, v0)
    elif isinstance(method, Midpoint):
        vm = v0 + 0.5 * dt * slope(x0, v0)
        x, v = x0 + dt * vm, v0 + dt * slope(x0 + 0.5 * dt * v0, vm)
    else:
        k1x, k1v = v0, slope(x0, v0)
        k2x = v0 + 0.5 * dt * k1v
        k2v = slope(x0 + 0.5 * dt * k1x, k2x)
        k3x = v0 + 0.5 * dt * k2v
        k3v = slope(x0 + 0.5 * dt * k2x, k3x)
        k4x = v0 + dt * k3v
        k4v = slope(x0 + dt * k3x, k4x)
        x = x0 + (dt / 6.0) * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        v = v0 + (dt / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    resolve_contacts(model, x0, v0, x, v, dt)
    return x, v


@pytest.mark.parametrize("method", [ExplicitEuler, Midpoint, RK4])
def test_single_body_trajectory_is_bit_for_bit_the_issue20_step(method, monkeypatch):
    def no_body_contact(*args):
        raise AssertionError("body contact ran for a single body")

    monkeypatch.setattr(body_contact.BodyContact, "resolve", no_body_contact)
    model = model_of(ON_THE_PLANE, cube((0.0, PLANE_TOP + SIZE / 2 + 0.05, 0.0), (1.0, -3.0, 0.0),
                                        extra="angular_velocity = [0.5, 0.0, 0.3]"))
    integrator = method(model)
    assert integrator.body_contact is None
    state = model.initial_state()
    x, v = state.x.copy(), state.v.copy()
    for _ in range(300):  # it lands (0.05 m at 3 m/s) and bounces within these steps
        state = integrator.step(state, 0.001)
        x, v = issue20_step(integrator, model, type(state)(x, v, 0.0), 0.001)
        assert np.array_equal(state.x, x) and np.array_equal(state.v, v)
    assert x[:, 1].min() < PLANE_TOP + 0.05  # it did reach the plane


def test_bodies_apart_move_as_if_alone():
    """Two cubes far apart in free space: each moves bit for bit as it does alone."""
    a = cube((-10.0, 0.0, 0.0), (1.0, 0.5, 0.0), rotation=30.0,
             extra="angular_velocity = [0.0, 2.0, 1.0]")
    b = cube((10.0, 0.0, 0.0), (-1.0, 0.0, 0.3))
    pair = model_of(EMPTY_SPACE, a, b)
    for name, dt in EXPLICIT:
        both = Simulation(pair, name, dt)
        alone = [Simulation(model_of(EMPTY_SPACE, body), name, dt) for body in (a, b)]
        both.step(200)
        for sim in alone:
            sim.step(200)
        assert np.array_equal(both.state.x, np.concatenate([s.state.x for s in alone]))
        assert np.array_equal(both.state.v, np.concatenate([s.state.v for s in alone]))
