"""The adaptive integrators with contact: a located impact keeps the error at the tolerance
(a bounce against its closed form), the presets' terrains run as with the fixed-step methods
and the plane preset comes to rest."""
from __future__ import annotations

import math

import numpy as np
import pytest

from core_helpers import center_of_mass, run_recording, two_particle_model
from softbody_app.core import Simulation, State, load_preset
from softbody_app.core.colliders import Plane
from softbody_app.core.model import ContactParameters
from test_presets import CHECKS

G, HEIGHT, RESTITUTION = 9.8, 1.0, 0.8  # m/s^2, m, e
#: s after the impact at which the rebound is compared with the closed form
AFTER = 0.2


def bounce_error(integrator, dt, **tolerances):
    """Two free particles dropped from HEIGHT onto the plane y = 0: |y - y_exact| (m) and
    |v - v_exact| (m/s) AFTER s past the impact, and the run's stats."""
    model = two_particle_model(0.0, 0.0, 1.0, 1.0, gravity=(0.0, -G, 0.0),
                               colliders=(Plane((0.0, 0.0, 0.0), (0.0, 1.0, 0.0)),),
                               contact=ContactParameters(restitution=RESTITUTION, friction=0.0))
    sim = Simulation(model, integrator, dt, **tolerances)
    sim.reset(State(np.array([[0.0, HEIGHT, 0.0], [1.0, HEIGHT, 0.0]]), np.zeros((2, 3)), 0.0))
    impact = math.sqrt(2 * HEIGHT / G)
    rebound = RESTITUTION * G * impact
    sim.advance(impact + AFTER)
    y_exact = rebound * AFTER - G * AFTER ** 2 / 2
    v_exact = rebound - G * AFTER
    return abs(sim.state.x[0, 1] - y_exact), abs(sim.state.v[0, 1] - v_exact), sim.stats


@pytest.mark.parametrize("integrator", ["dopri5", "dop853"])
@pytest.mark.parametrize("tolerance", [1e-3, 1e-5, 1e-7])
def test_a_located_impact_keeps_the_error_at_the_tolerance(integrator, tolerance):
    # dt = 0.1 s, an impact inside a step: the touch is located (the step before ends just
    # above the plane) and the rebound then follows the closed form to within 10 tolerances
    # (m and m/s); a fixed step smears the impact over a step: rk4 at 0.1 ms is 1e-4 off
    y_error, v_error, stats = bounce_error(integrator, 0.1, rtol=tolerance, atol=tolerance)
    assert stats["event_retries"] >= 1
    assert y_error < 10 * tolerance and v_error < 10 * tolerance
    _, rk4_error, rk4 = bounce_error("rk4", 1e-4)
    assert rk4_error > 1e-4 and stats["force_evaluations"] < rk4["force_evaluations"] / 40


def small(preset: str, integrator: str = "dopri5"):
    return load_preset(preset).with_values({"body.n": 4, "solver.integrator": integrator,
                                            "solver.rtol": 1e-4})


@pytest.mark.parametrize("preset", list(CHECKS))
def test_presets_run_under_dopri5_like_the_fixed_step_methods(preset):
    # the checks of test_presets.py: finite, never deeper than the contact tolerance, no energy
    # from nowhere, and each terrain's own outcome (resting, sliding, in the bowl's bottom)
    scene = small(preset)
    sim, start, deepest, highest = run_recording(scene, "dopri5", 0.01, 3.0, sample_every=5)
    assert np.isfinite(sim.state.x).all() and np.isfinite(sim.state.v).all()
    assert sim.time == pytest.approx(3.0)
    assert deepest <= sim.model.contact.tolerance
    assert highest - start <= 1e-6 * abs(start)
    if preset != "plane":  # the small cube still bounces at 3 s: its rest is the next test's
        CHECKS[preset](sim, scene)


def test_plane_preset_comes_to_rest_under_dopri5():
    scene = small("plane")
    sim = Simulation.from_scene(scene)
    sim.dt = 0.01
    kinetic, deepest = [], 0.0
    for _ in range(16):
        sim.advance(0.5)
        kinetic.append(sim.energies()["kinetic"])
        deepest = max(deepest, sim.max_penetration())
    assert np.isfinite(sim.state.x).all()
    assert deepest == 0.0  # impacts put particles back on the plane within the step
    assert kinetic[-1] < 1e-3 * max(kinetic)
    assert max(kinetic[-3:]) < 1e-2 * max(kinetic[:4])
    # at rest where rk4 at 1 ms puts the small cube (it tumbles about 6 m before it settles)
    reference = Simulation.from_scene(scene.with_values({"solver.integrator": "rk4", "solver.dt": 0.001}))
    reference.advance(8.0)
    com = center_of_mass(sim.model, sim.state.x)
    assert np.linalg.norm(com - center_of_mass(sim.model, reference.state.x)) < 0.1
    assert 0.35 * 4.0 < com[1] + 1.0 < 0.75 * 4.0  # on a face or an edge, not flying
    stats = sim.stats
    assert stats["event_retries"] > 0 and stats["rejected_steps"] > 0  # impacts located, counted


MU, SLIDE_SPEED = 0.3, 1.0  # friction coefficient, m/s


def slide_error(integrator, dt, **tolerances):
    """Two particles resting on the plane y = 0, sliding along z at SLIDE_SPEED under Coulomb
    friction: |z - z_stop| (m) after they have stopped, z_stop = v^2 / (2 mu g), and the stats."""
    model = two_particle_model(100.0, 0.0, 1.0, 1.0, gravity=(0.0, -G, 0.0),
                               colliders=(Plane((0.0, 0.0, 0.0), (0.0, 1.0, 0.0)),),
                               contact=ContactParameters(restitution=RESTITUTION, friction=MU))
    sim = Simulation(model, integrator, dt, **tolerances)
    velocity = np.array([[0.0, 0.0, SLIDE_SPEED]] * 2)
    sim.reset(State(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), velocity, 0.0))
    stop = SLIDE_SPEED / (MU * G)  # s
    sim.advance(2 * stop)
    return abs(sim.state.x[0, 2] - SLIDE_SPEED ** 2 / (2 * MU * G)), sim.stats


@pytest.mark.parametrize("integrator", ["dopri5", "dop853"])
@pytest.mark.parametrize("tolerance", [1e-3, 1e-5])
def test_sliding_friction_stops_where_coulomb_stops_it(integrator, tolerance):
    # dt = 1 s: the controller alone picks the steps.  The friction stops a sliding particle
    # in a time set by the tolerance, not by the step: were it the step (the fixed-step
    # rule), a long step of the smooth slide would stop the particles up to mu g h^2 / 2
    # early, an error the embedded estimate cannot see
    error, stats = slide_error(integrator, 1.0, rtol=tolerance, atol=tolerance)
    assert error < 10 * tolerance
    assert stats["steps"] < 2000


def test_a_step_without_an_impact_hands_its_last_slope_to_the_next():
    # with the friction time fixed, a stage's contact forces depend on the stage alone: the
    # last stage of a step that no impact changed is the next step's first, exactly
    scene = small("plane").with_values({"solver.rtol": 1e-5})
    runs = []
    for reuse in (True, False):
        sim = Simulation.from_scene(scene)
        sim.dt = 1.0
        sim.integrator._fsal_contact = reuse
        sim.advance(1.5)  # the fall, the impacts and the first rocking
        runs.append(sim)
    fsal, fresh = runs
    np.testing.assert_array_equal(fsal.state.x, fresh.state.x)
    np.testing.assert_array_equal(fsal.state.v, fresh.state.v)
    assert fsal.stats["steps"] == fresh.stats["steps"]
    saved = fresh.stats["force_evaluations"] - fsal.stats["force_evaluations"]
    assert saved >= 0.5 * fsal.stats["steps"]
