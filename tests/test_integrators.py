"""The explicit integrators against closed forms: damped spring, free fall, convergence order,
and the stability limit (divergence is caught and the suggested dt runs)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from core_helpers import EXPLICIT, center_of_mass, two_particle_model
from softbody_app.core import Scene, Simulation, SimulationDiverged, State, build_model, load_preset

ORDERS = {"explicit-euler": 1, "midpoint": 2, "rk4": 4}


# --- a single damped spring --------------------------------------------------------------
K, D, MASS, REST, STRETCH = 50.0, 0.5, 1.0, 1.0, 0.2   # N/m, N s/m, kg, m, m
OMEGA0 = math.sqrt(2 * K / MASS)     # 1/s: the relative coordinate has reduced mass m/2
GAMMA = D / MASS                     # 1/s: s'' + 2 (D/m) s' + (2K/m) s = 0
OMEGA_D = math.sqrt(OMEGA0 ** 2 - GAMMA ** 2)


def stretch_exact(t):
    """Underdamped closed form for s = l - r with s(0) = STRETCH, s'(0) = 0."""
    return math.exp(-GAMMA * t) * (STRETCH * math.cos(OMEGA_D * t)
                                   + GAMMA * STRETCH / OMEGA_D * math.sin(OMEGA_D * t))


def damped_spring_error(name, dt, duration=2.0, sample_every=20):
    """Largest |s_numeric - s_exact| (m) over the run, and the final centre of mass."""
    sim = Simulation(two_particle_model(K, D, MASS, REST), name, dt)
    sim.reset(State(np.array([[-STRETCH / 2, 0.0, 0.0], [REST + STRETCH / 2, 0.0, 0.0]]),
                    np.zeros((2, 3)), 0.0))
    worst = 0.0
    for _ in range(int(round(duration / dt)) // sample_every):
        sim.step(sample_every)
        s = sim.state.x[1, 0] - sim.state.x[0, 0] - REST
        worst = max(worst, abs(s - stretch_exact(sim.time)))
    return worst, sim.state


@pytest.mark.parametrize("name", list(ORDERS))
def test_damped_spring_matches_closed_form(name):
    p, duration, dt = ORDERS[name], 2.0, 1e-3
    error, state = damped_spring_error(name, dt, duration)
    error_half, _ = damped_spring_error(name, dt / 2, duration)
    # leading-order global error of an order-p method: A (w T) (w h)^p / (p + 1)!
    bound = STRETCH * OMEGA0 * duration * (OMEGA0 * dt) ** p / math.factorial(p + 1)
    assert error < bound
    assert error_half < bound / 2 ** p
    assert error / error_half == pytest.approx(2 ** p, rel=0.2)
    # the motion stays on the spring's axis and the centre of mass does not move
    assert np.allclose(state.x[:, 1:], 0.0, atol=1e-15)
    assert np.allclose(state.x.mean(axis=0), [REST / 2, 0.0, 0.0], atol=1e-12)


# --- convergence order on the smooth free scene ------------------------------------------
@pytest.fixture(scope="module")
def free_model():
    """The free preset (no terrain, no gravity, undamped, spinning) with 4^3 particles."""
    return build_model(load_preset("free").with_values({"body.n": 4}))


def positions_at(model, name, dt, duration):
    sim = Simulation(model, name, dt)
    sim.step(int(round(duration / dt)))
    assert sim.time == pytest.approx(duration)
    return sim.state.x


@pytest.mark.parametrize("name, dts", [
    ("explicit-euler", [4e-4, 2e-4, 1e-4, 5e-5]),
    ("midpoint", [4e-3, 2e-3, 1e-3, 5e-4]),
    ("rk4", [4e-3, 2e-3, 1e-3, 5e-4]),
])
def test_measured_convergence_order(free_model, name, dts):
    duration = 0.2
    reference = positions_at(free_model, "rk4", 1e-4, duration)
    errors = [np.abs(positions_at(free_model, name, dt, duration) - reference).max() for dt in dts]
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert slope == pytest.approx(ORDERS[name], abs=0.3)
    assert errors[-1] > 1e-12  # still above round-off, so the slope measures truncation


# --- free fall ---------------------------------------------------------------------------
@pytest.mark.parametrize("name, dt", EXPLICIT)
def test_free_fall_of_centre_of_mass(name, dt):
    v0, g = np.array([1.0, 2.0, 0.5]), np.array([0.0, -9.8, 0.0])
    scene = Scene().with_values({"body.n": 3, "body.rotation": 30.0, "body.velocity": list(v0)})
    sim = Simulation(build_model(scene), name, dt)
    x0 = center_of_mass(sim.model, sim.state.x)
    duration = 1.0
    sim.advance(duration)
    t = sim.time
    com = center_of_mass(sim.model, sim.state.x)
    exact = x0 + v0 * t + 0.5 * g * t * t
    assert np.allclose(sim.state.v, v0 + g * t, atol=1e-9)
    if name == "explicit-euler":
        # x_k = x0 + v0 t + g dt^2 k (k - 1)/2: lags the parabola by exactly g t dt / 2
        assert np.allclose(com - exact, -0.5 * g * t * dt, atol=1e-9)
        assert np.linalg.norm(com - exact) <= 0.5 * 9.8 * t * dt + 1e-9
    else:
        assert np.allclose(com, exact, atol=1e-9)
    # a rigid translation stretches no spring
    e = sim.model.spring_ends
    lengths = np.linalg.norm(sim.state.x[e[:, 0]] - sim.state.x[e[:, 1]], axis=1)
    assert np.abs(lengths - sim.model.rest_length).max() < 1e-9


# --- stability limit and divergence ------------------------------------------------------
@pytest.fixture(scope="module")
def reference_sim():
    return Simulation.from_scene(load_preset("plane"))


def test_fastest_mode_and_stable_limits_of_reference_scene(reference_sim):
    lam = reference_sim.fastest_mode()
    # reference scene: an overdamped top mode, lambda ~ -976 1/s (damping-limited)
    assert lam.real == pytest.approx(-976.0, rel=0.02)
    assert abs(lam.imag) < 1e-6 * abs(lam.real)
    assert reference_sim.stable_dt_limit("explicit-euler") == pytest.approx(2.0 / abs(lam), rel=0.01)
    assert reference_sim.stable_dt_limit("midpoint") == pytest.approx(2.0 / abs(lam), rel=0.01)
    assert reference_sim.stable_dt_limit("rk4") == pytest.approx(2.785 / abs(lam), rel=0.01)


def test_explicit_euler_beyond_its_limit_diverges_and_suggested_dt_runs():
    sim = Simulation.from_scene(load_preset("plane").with_values({"solver.dt": 0.004}))
    assert sim.integrator_name == "explicit-euler" and sim.dt == 0.004
    with pytest.raises(SimulationDiverged) as info:
        sim.advance(3.0)
    exc = info.value
    assert exc.integrator == "explicit-euler"
    assert exc.dt == 0.004
    assert 0.0 < exc.time < 3.0
    message = str(exc)
    assert "explicit-euler" in message and "dt=0.004" in message and f"t={exc.time:.4f}" in message
    assert f"{exc.suggested_dt:.3g}" in message
    # stepping stopped at the last finite state
    assert sim.time == pytest.approx(exc.time)
    assert np.all(np.isfinite(sim.state.x)) and np.all(np.isfinite(sim.state.v))
    # the suggestion is inside the linear limit 2/|lambda| ~ 2.05 ms ...
    assert 0.5 * 2.0 / 976.0 < exc.suggested_dt < 2.0 / 976.0
    # ... and actually runs: 2 s from the start, including the landing, without diverging
    sim.reset()
    sim.dt = exc.suggested_dt
    sim.advance(2.0)
    assert np.all(np.isfinite(sim.state.x))
    assert sim.max_penetration() <= sim.model.contact.tolerance
    assert np.abs(sim.state.v).max() < 50.0


@pytest.mark.parametrize("name, factor, diverges", [
    ("midpoint", 1.15, True), ("rk4", 1.15, True), ("rk4", 0.9, False)])
def test_stability_limit_is_where_divergence_starts(name, factor, diverges):
    """Just above the predicted limit a method blows up (from round-off, in the air); below it runs."""
    scene = load_preset("plane").with_values({"body.center": [0.0, 20.0, 0.0]})
    sim = Simulation.from_scene(scene)
    sim.set_integrator(name)
    sim.dt = factor * sim.stable_dt_limit(name)
    if diverges:
        with pytest.raises(SimulationDiverged):
            sim.advance(1.0)
    else:
        sim.advance(1.0)
        assert np.all(np.isfinite(sim.state.x))


@pytest.mark.parametrize("name, dt", EXPLICIT)
def test_stepping_never_changes_the_model(name, dt):
    model = build_model(load_preset("plane").with_values({"body.n": 3, "body.center": [0.0, 1.2, 0.0]}))
    arrays = {k: getattr(model, k).copy() for k in ("rest_positions", "initial_velocities", "mass",
                                                    "spring_ends", "rest_length", "spring_stiffness",
                                                    "spring_damping", "spring_type", "gravity")}
    sim = Simulation(model, name, dt)
    sim.advance(0.5)                                           # lands: contact runs too
    assert sim.time == pytest.approx(0.5) and np.abs(sim.state.x - model.rest_positions).max() > 0.1
    for key, before in arrays.items():
        assert np.array_equal(getattr(model, key), before), key
        assert not getattr(model, key).flags.writeable, key
    sim.reset()                                                # reset returns to the model's initial state
    assert sim.time == 0.0 and np.array_equal(sim.state.x, model.rest_positions)


@pytest.mark.parametrize("name, eigenvalue, limit", [
    ("explicit-euler", -1000.0, 2.0 / 1000.0),                 # |1 + z| <= 1 on the negative real axis
    ("midpoint", -1000.0, 2.0 / 1000.0),
    ("rk4", -1000.0, 2.7853 / 1000.0),
    ("rk4", 100.0j, 2.8284 / 100.0),                           # RK4 reaches 2 sqrt 2 on the imaginary axis
])
def test_stable_dt_limit_of_known_eigenvalues(name, eigenvalue, limit):
    from softbody_app.core.stability import stable_dt_limit
    assert stable_dt_limit(name, eigenvalue) == pytest.approx(limit, rel=2e-3)
    assert stable_dt_limit("implicit-euler", eigenvalue) == math.inf


def test_simulation_rejects_unknown_integrator_and_bad_dt():
    model = build_model(Scene().with_values({"body.n": 2}))
    with pytest.raises(ValueError, match="explicit-euler, midpoint, rk4, implicit-euler"):
        Simulation(model, "verlet", 0.001)
    with pytest.raises(ValueError, match="dt"):
        Simulation(model, "rk4", 0.0)
