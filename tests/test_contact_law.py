"""The contact law written once (``core.contact_law``): a continuous restitution and the Coulomb cap."""
from __future__ import annotations

import numpy as np
import pytest

from softbody_app.core.contact_law import (coulomb_fractions, coulomb_tangential, normal_velocity_after,
                                           rebound_speed, rebound_speeds, restitution_coefficient)

E, THRESHOLD = 0.8, 0.5


def test_rebound_is_continuous_through_the_threshold():
    v = np.linspace(0.0, 4.0 * THRESHOLD, 400001)
    rebound = rebound_speeds(v, E, THRESHOLD)
    # Lipschitz: the largest jump between neighbouring speeds is the slope bound times the spacing
    slope = np.max(np.abs(np.diff(rebound)) / np.diff(v))
    assert slope < 3.0 * E, slope
    # the old rule jumped by e v_th = 0.4 m/s at the threshold; this one is continuous there
    assert rebound_speed(THRESHOLD * (1 + 1e-9), E, THRESHOLD) < 1e-15


def test_resting_contact_is_quiet_and_fast_impacts_are_newtons():
    g_h = 9.81 / 60  # one implicit step of gravity at 1/60 s, the largest default dt
    for approach in (0.0, g_h, 2 * g_h, 3 * g_h, THRESHOLD):
        assert rebound_speed(approach, E, THRESHOLD) == 0.0
    for approach in (2 * THRESHOLD, 4.1, 50.0):
        assert rebound_speed(approach, E, THRESHOLD) == pytest.approx(E * approach, rel=1e-15)


def test_rebound_never_exceeds_newtons_and_grows_with_the_approach():
    v = np.linspace(0.0, 3.0, 30001)
    rebound = rebound_speeds(v, E, THRESHOLD)
    assert np.all(rebound <= E * v + 1e-15)
    assert np.all(np.diff(rebound) >= 0.0)
    e = np.array([restitution_coefficient(s, E, THRESHOLD) for s in v])
    assert e.min() == 0.0 and e.max() == E and np.all(np.diff(e) >= 0.0)


def test_without_a_threshold_every_approach_rebounds_at_e():
    assert rebound_speed(1e-6, E, 0.0) == pytest.approx(E * 1e-6)
    assert rebound_speed(0.0, E, 0.0) == 0.0


def test_normal_velocity_after_an_impact_is_never_approaching():
    assert normal_velocity_after(-0.3, 0.2, E, THRESHOLD) == 0.0       # slow: inelastic
    assert normal_velocity_after(0.7, 2.0, E, THRESHOLD) == pytest.approx(1.6)  # the rebound
    assert normal_velocity_after(2.0, 2.0, E, THRESHOLD) == 2.0        # already leaving faster


def test_coulomb_cap_cuts_a_change_to_the_cone():
    assert coulomb_tangential(0.1, 1.0, 0.3) == 1.0            # fits: the slip stops (sticking)
    assert coulomb_tangential(3.0, 1.0, 0.3) == pytest.approx(0.1)  # sliding: mu dv_n / |dv_t|
    assert coulomb_tangential(3.0, 0.0, 0.3) == 0.0            # no normal push, no friction
    assert coulomb_tangential(3.0, 1.0, 0.0) == 0.0
    vt = np.array([0.1, 3.0, 3.0])
    assert np.allclose(coulomb_fractions(vt, np.array([1.0, 1.0, 0.0]), 0.3), [1.0, 0.1, 0.0])
    # the allowed change never leaves the cone
    rng = np.random.default_rng(0)
    vt, jn = rng.uniform(0, 5, 1000), rng.uniform(0, 5, 1000)
    assert np.all(coulomb_fractions(vt, jn, 0.4) * vt <= 0.4 * jn + 1e-12)


def _free_particles(count):
    """``count`` free 1 kg particles (a lattice without springs, nor self-contact: nothing
    acts between them) over the plane preset's plane."""
    from softbody_app.core import build_model, load_preset
    n = round(count ** (1 / 3))
    off = {f"springs.{t}.{c}": 0.0 for t in ("structural", "shear", "bending") for c in ("stiffness", "damping")}
    return build_model(load_preset("plane").with_values(
        {"body.n": n, "body.size": 1.0, "body.rotation": 0.0, "body.center": [0.0, 0.0, 0.0],
         "body_contact.self_contact": False, **off}))


@pytest.mark.parametrize("name, dt", [("explicit-euler", 1e-3), ("midpoint", 1e-3), ("rk4", 2e-3),
                                      ("implicit-euler", 1 / 60)])
def test_a_particle_dropped_on_the_plane_rebounds_continuously_with_its_approach(name, dt):
    """A dense sweep of approach speeds through the threshold, each particle its own drop: the
    rebound after the impact step has no jump (the old rule jumped by e v_th = 0.4 m/s)."""
    from softbody_app.core.model import State
    from softbody_app.core.simulation import Simulation
    model = _free_particles(1000)
    count = model.num_particles
    approach = np.linspace(0.1, 1.5, count)          # m/s, through v_th = 0.5 and 2 v_th
    x = model.rest_positions.copy()
    x[:, 1] = -1.0 + 1e-5 * dt / 1e-3                # all reach the plane within the first step
    v = np.zeros((count, 3))
    v[:, 1] = -approach
    sim = Simulation(model, name, dt)
    sim.reset(State(x, v, 0.0))
    rebound = sim.step(1).v[:, 1]
    c = model.contact
    slope = np.max(np.abs(np.diff(rebound)) / np.diff(approach))
    assert slope < 3.0 * c.restitution, slope       # Lipschitz: the law's 2.97 e, no step
    slow = approach <= c.restitution_threshold
    assert np.all(np.abs(rebound[slow]) <= 1e-12)    # resting contact: no bounce
    fast = approach >= 2 * c.restitution_threshold
    assert np.allclose(rebound[fast], c.restitution * approach[fast], rtol=1e-12, atol=1e-12)
    assert np.all(rebound <= c.restitution * approach + 1e-12)
