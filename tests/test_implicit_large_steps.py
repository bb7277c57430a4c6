"""Implicit Euler at large steps (issue 20): Coulomb friction, resting contact, steps up to
1 s, and backward Euler at every step size.  Measurements and reasoning:
docs/implicit-contact.md."""
from __future__ import annotations

import numpy as np
import pytest

from softbody_app.core import Simulation, build_model, load_preset

G = 9.8
MU = 0.3
SPRING_KINDS = ("structural", "shear", "bending")
STEPS = (1 / 60, 0.05, 0.1)          # s: a display frame up to the largest
STIFFNESSES = (2000.0, 1e5)          # N/m on every spring: the reference cube and a stiff one


def _stiffness(k):
    return {f"springs.{kind}.stiffness": k for kind in SPRING_KINDS}


def _implicit(preset, dt, values):
    return Simulation.from_scene(load_preset(preset).with_values({
        "solver.integrator": "implicit-euler", "solver.dt": dt, **values}))


@pytest.mark.parametrize("stiffness", STIFFNESSES)
@pytest.mark.parametrize("dt", STEPS)
def test_sliding_cube_brakes_at_mu_g(dt, stiffness):
    """A flat n = 4 cube resting on the plane, sliding at 3 m/s with mu = 0.3: Coulomb's
    kinetic friction brakes it at mu g = 2.94 m/s^2, whatever the step (before issue 20
    0.74 m/s^2 at 0.1 s with K = 1e5: the friction held a quarter of the load)."""
    sim = _implicit("plane", dt, {"body.n": 4, "body.rotation": 0.0, "body.center": [0.0, 1.0, 0.0],
                                  "body.velocity": [3.0, 0.0, 0.0], "contact.friction": MU,
                                  **_stiffness(stiffness)})
    times, speeds = [], []
    while sim.time < 0.8 - 1e-9:
        sim.step()
        times.append(sim.time)
        speeds.append(sim.state.v[:, 0].mean())
    times, speeds = np.array(times), np.array(speeds)
    sliding = (times > 0.1) & (speeds > 0.3)   # after the first step's settling, before it stops
    assert sliding.sum() >= 5
    braking = -np.polyfit(times[sliding], speeds[sliding], 1)[0]
    assert braking == pytest.approx(MU * G, rel=0.02)
    assert np.abs(sim.state.v[:, 1]).max() < 0.05   # it slid on the plane; no hopping


SLOPE = np.deg2rad(30.0)   # tan = 0.577


@pytest.mark.parametrize("stiffness", STIFFNESSES)
@pytest.mark.parametrize("dt", STEPS)
def test_cube_sticks_where_mu_exceeds_the_slope(dt, stiffness):
    """Gravity tilted by 30 degrees, mu = 0.7 > tan 30 = 0.577: the cube, set down at rest,
    stays where it is (its bottom layer moves less than 1 mm along the plane over 2 s).  Just below the
    cone's edge, so a friction that is not mu J_n would let it creep."""
    sim = _implicit("plane", dt, {
        "body.n": 4, "body.rotation": 0.0, "body.center": [0.0, 1.0, 0.0],
        "world.gravity": [G * np.sin(SLOPE), -G * np.cos(SLOPE), 0.0], "contact.friction": 0.7,
        **_stiffness(stiffness)})
    sim.advance(0.5)  # settle onto the plane
    layer = sim.state.x[:, 1] < -1.0 + 0.01
    start = sim.state.x[layer].copy()
    sim.advance(2.0)
    assert layer.sum() == 16
    along_the_plane = (sim.state.x[layer] - start)[:, [0, 2]]
    assert np.linalg.norm(along_the_plane, axis=1).max() < 1e-3
    assert np.abs(sim.state.v).max() < 1e-3


@pytest.mark.parametrize("stiffness", STIFFNESSES)
@pytest.mark.parametrize("dt", [0.06, 0.1])
def test_resting_plane_preset_is_quiet_above_the_restitution_step(dt, stiffness):
    """g dt above restitution_threshold (0.5 m/s, dt > 0.051 s): one step of gravity is not an
    impact, so the landed cube comes to rest (before issue 20 its bottom layer was kicked up
    every other step for ever, 3.8-20.9 J of kinetic energy)."""
    sim = _implicit("plane", dt, _stiffness(stiffness))
    assert G * dt > sim.model.contact.restitution_threshold
    sim.advance(9.0)
    assert sim.energies()["kinetic"] < 1e-3
    assert sim.state.x[:, 1].min() > -1.0 - 1e-9          # on the plane, not in it
    assert sim.state.x[:, 1].min() < -1.0 + 1e-6


@pytest.mark.parametrize("dt", [0.1, 0.25, 0.5, 1.0])
def test_plane_preset_at_large_steps_never_gains_energy_and_comes_to_rest(dt):
    """The plane preset (8.8e4 J) for its 5 s at steps up to 1 s: the total energy is never
    above its start (before issue 20 1.1e8 J at dt = 1 s, from kept unconverged steps), and
    it ends on the plane, nearly at rest.  Steps whose solve does not converge are taken in
    halved substeps, counted as one step each."""
    sim = _implicit("plane", dt, {})
    start = sim.energies()["total"]
    top = start
    steps = int(round(5.0 / dt))
    for _ in range(steps):
        sim.step()
        top = max(top, sim.energies()["total"])
    assert sim.steps == steps and sim.time == pytest.approx(5.0)
    assert top <= start
    assert sim.energies()["kinetic"] < 1e-4 * start        # 8.8 J of 8.8e4
    assert sim.max_penetration() <= 1e-9
    assert sim.state.x[:, 1].min() < -1.0 + 1e-6            # resting on the plane
    if dt >= 0.5:
        assert sim.stats["split_steps"] > 0   # these steps are where substepping is needed


def _rms(a, b):
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


@pytest.mark.parametrize("dt", [2.5e-4, 1e-3])
def test_default_tolerance_solves_backward_euler(dt):
    """The spinning free cube (n = 10), 0.1 s: the default run lies within 5 % of backward
    Euler's own error (against RK4 at 25 us) of a tightly solved backward Euler run.  With a
    fixed 1e-4 m/s tolerance the default run at 0.25 ms was 15 % of that error away (the
    solve's error accumulates over the steps while backward Euler's shrinks with dt)."""
    model = build_model(load_preset("free"))
    reference = Simulation(model, "rk4", 2.5e-5)
    reference.advance(0.1)
    tight = Simulation(model, "implicit-euler", dt, newton_tolerance=1e-10, cg_tolerance=1e-10)
    tight.advance(0.1)
    default = Simulation(model, "implicit-euler", dt)
    default.advance(0.1)
    backward_euler_error = _rms(tight.state.x, reference.state.x)
    assert backward_euler_error > 1e-5   # the error to compare against is resolved
    assert _rms(default.state.x, tight.state.x) < 0.05 * backward_euler_error
