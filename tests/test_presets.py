"""Every preset for 3 s with every explicit integrator at a dt it is stable at (full size, n = 10):
finite, never deeper than the tolerance, never more energy than at the start, and the cube ends
where physics says."""
from __future__ import annotations

import math

import numpy as np
import pytest

from core_helpers import INTEGRATORS, angular_momentum, center_of_mass, run_recording
from softbody_app.core import Simulation, SimulationDiverged, load_preset, preset_names

G = 9.8
DURATION = 3.0


def test_presets_load_by_name():
    cube_presets = {"plane", "tilted-plane", "sphere", "bowl", "free"}
    # the scenes of several bodies and of other shapes: tests/test_presets_bodies.py
    assert set(preset_names()) == cube_presets | {"two-cubes", "jelly-ball", "gummy-star"}
    assert {name: load_preset(name).terrain for name in cube_presets} == {
        "plane": "plane", "tilted-plane": "tilted-plane", "sphere": "custom", "bowl": "bowl", "free": "none"}
    sphere = load_preset("sphere")
    assert [c.type for c in sphere.colliders] == ["sphere", "plane"]     # a ball above a floor
    assert load_preset("free").world.gravity == (0.0, 0.0, 0.0)
    reference = load_preset("plane")                                     # the reference scene
    assert (reference.body.n, reference.body.size, reference.body.mass) == (10, 4.0, 1.0)
    assert reference.springs.shear.stiffness == 2000.0 and reference.springs.bending.damping == 60.0
    assert (reference.contact.restitution, reference.contact.friction, reference.contact.tolerance) == (0.8, 0.3, 0.01)


def check_plane(sim, scene):
    x = sim.state.x
    size = scene.body.size
    phi = x[:, 1] + 1.0
    com = center_of_mass(sim.model, x)
    assert phi.min() <= 2 * scene.contact.tolerance                     # on the plane, not flying
    # between squashed flat on a face (size/2 minus sag) and standing on an edge (size/sqrt 2)
    assert 0.35 * size < com[1] + 1.0 < 0.75 * size
    assert math.hypot(com[0], com[2]) < size                            # landed where it fell
    drop = sim.model.mass.sum() * G * (scene.body.center[1] + 1.0 - size / 2)
    assert sim.energies()["kinetic"] < 0.1 * drop                       # nearly all of the drop is gone


def check_tilted_plane(sim, scene):
    x = sim.state.x
    com = center_of_mass(sim.model, x)
    start = np.asarray(scene.body.center)
    assert com[0] - start[0] > 5.0 and com[1] - start[1] < -5.0        # went down the slope (+x)
    height = (com[0] + com[1]) / math.sqrt(2)                           # above the plane y = -x
    assert 0.3 * scene.body.size < height < 0.9 * scene.body.size       # on the slope, not in the air
    # nothing pushes it sideways; the explicit methods keep the mirror symmetry to rounding,
    # implicit Euler's stick/slip decisions on inexact (1e-4 m/s) iterative solves amplify
    # rounding through the tumble: allow 1 % of the distance it travelled
    travelled = float(np.linalg.norm(com - start))
    drift = 0.01 * travelled if sim.integrator_name == "implicit-euler" else 1e-6
    assert abs(com[2]) < drift


def check_sphere(sim, scene):
    x = sim.state.x
    com = center_of_mass(sim.model, x)
    ball = next(c for c in sim.model.colliders if c.kind == "sphere")
    floor = next(c for c in sim.model.colliders if c.kind == "plane")
    off_axis = math.hypot(com[0] - ball.center[0], com[2] - ball.center[2])
    on_floor = floor.signed_distance(x).min() <= 2 * scene.contact.tolerance
    assert off_axis > ball.radius or on_floor                           # slid off the ball
    assert com[1] < ball.center[1] + ball.radius                        # below the top of the ball
    assert ball.signed_distance(x).min() >= -scene.contact.tolerance


def check_bowl(sim, scene):
    x = sim.state.x
    bowl = sim.model.colliders[0]
    c = np.asarray(bowl.center)
    assert np.linalg.norm(x - c, axis=1).max() <= bowl.radius + scene.contact.tolerance  # inside
    assert x[:, 1].max() < c[1]                                         # below the rim
    bottom = c - np.array([0.0, bowl.radius, 0.0])
    assert np.linalg.norm(center_of_mass(sim.model, x) - bottom) < bowl.radius / 2  # near the bottom


def check_free(sim, scene, start_momentum, tolerance):
    x, v = sim.state.x, sim.state.v
    assert np.abs(center_of_mass(sim.model, x) - np.asarray(scene.body.center)).max() < 1e-9
    assert np.abs((sim.model.mass[:, None] * v).sum(axis=0)).max() < 1e-9
    L = angular_momentum(sim.model, x, v)
    assert np.linalg.norm(L - start_momentum) < tolerance * np.linalg.norm(start_momentum)


CHECKS = {"plane": check_plane, "tilted-plane": check_tilted_plane, "sphere": check_sphere, "bowl": check_bowl}


@pytest.mark.parametrize("integrator, dt", INTEGRATORS)
@pytest.mark.parametrize("preset", list(CHECKS))
def test_preset_three_seconds(preset, integrator, dt):
    scene = load_preset(preset)
    sim, start, deepest, highest = run_recording(scene, integrator, dt, DURATION)
    assert np.all(np.isfinite(sim.state.x)) and np.all(np.isfinite(sim.state.v))
    assert sim.time == pytest.approx(DURATION)
    assert deepest <= sim.model.contact.tolerance
    # dampers, restitution and friction only remove energy; explicit Euler may exceed the start
    # by its own bias, at most M g^2 t dt / 2 (its free-fall lag of g t dt / 2)
    allowance = sim.model.mass.sum() * G ** 2 * DURATION * dt / 2 if integrator == "explicit-euler" else 0.0
    assert highest - start <= allowance + 1e-6 * abs(start)
    CHECKS[preset](sim, scene)


@pytest.mark.parametrize("integrator, dt, tolerance", [("midpoint", 0.001, 1e-4), ("rk4", 0.002, 1e-6)])
def test_free_preset_three_seconds(integrator, dt, tolerance):
    """No terrain, no gravity, no dampers: momentum, angular momentum and energy are conserved."""
    scene = load_preset("free")
    sim = Simulation.from_scene(scene)
    L0 = angular_momentum(sim.model, sim.state.x, sim.state.v)
    sim, start, _, highest = run_recording(scene, integrator, dt, DURATION)
    check_free(sim, scene, L0, tolerance)
    assert sim.energies()["total"] == pytest.approx(start, rel=1e-3)


def test_explicit_euler_cannot_run_the_undamped_free_preset_at_1ms():
    """|1 + i w h| > 1 for every undamped mode: explicit Euler amplifies the spin's vibrations."""
    sim = Simulation.from_scene(load_preset("free"))
    sim.set_integrator("explicit-euler")
    sim.dt = 0.001
    with pytest.raises(SimulationDiverged) as info:
        sim.advance(DURATION)
    lam = sim.fastest_mode()
    assert abs(lam.real) < 1e-3 * abs(lam.imag)                       # purely oscillatory top mode
    assert info.value.suggested_dt < 0.01 * sim.dt                    # growth-bounded, so tiny


def free_euler_at_suggested_dt(n, duration):
    scene = load_preset("free").with_values({"body.n": n})
    sim = Simulation.from_scene(scene)
    sim.set_integrator("explicit-euler")
    dt = sim.suggested_dt()
    L0 = angular_momentum(sim.model, sim.state.x, sim.state.v)
    sim, start, _, _ = run_recording(scene, "explicit-euler", dt, duration, sample_every=1000)
    check_free(sim, scene, L0, 1e-3)
    assert sim.energies()["total"] == pytest.approx(start, rel=1e-3)


def test_free_preset_explicit_euler_at_suggested_dt_small():
    free_euler_at_suggested_dt(n=3, duration=0.5)


@pytest.mark.slow
def test_free_preset_explicit_euler_at_suggested_dt_full_size(request):
    """n = 10 for 3 s at dt ~ 4.4 us: about 700k steps (~165 s here); runs with ``-m slow``."""
    if "slow" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("full-size explicit Euler on the free preset takes minutes: select it with -m slow")
    free_euler_at_suggested_dt(n=10, duration=DURATION)
