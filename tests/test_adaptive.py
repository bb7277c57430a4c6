"""The error-controlled integrator (dopri5) against closed forms: the achieved error follows
the requested tolerance, the embedded pair has its orders, steps land on the requested
times, rejections are counted and a tolerance that cannot be met stops instead of hanging."""
from __future__ import annotations

import math

import numpy as np
import pytest

from core_helpers import two_particle_model
from softbody_app.core import Simulation, SimulationDiverged, State
from softbody_app.core import adaptive, dop853_tableau
from softbody_app.core.adaptive import Dop853, DormandPrince
from softbody_app.core.simulation import is_adaptive
from softbody_app.core.stability import STABILITY_POLYNOMIALS, runge_kutta_polynomial, stable_dt_limit

# the damped spring of test_integrators.py: s'' + 2 (D/m) s' + (2K/m) s = 0
K, D, MASS, REST, STRETCH = 50.0, 0.5, 1.0, 1.0, 0.2   # N/m, N s/m, kg, m, m
OMEGA0 = math.sqrt(2 * K / MASS)
GAMMA = D / MASS
OMEGA_D = math.sqrt(OMEGA0 ** 2 - GAMMA ** 2)


def stretch_exact(t):
    return math.exp(-GAMMA * t) * (STRETCH * math.cos(OMEGA_D * t)
                                   + GAMMA * STRETCH / OMEGA_D * math.sin(OMEGA_D * t))


def spring_start() -> State:
    return State(np.array([[-STRETCH / 2, 0.0, 0.0], [REST + STRETCH / 2, 0.0, 0.0]]), np.zeros((2, 3)), 0.0)


def spring_sim(dt, rtol, atol=None, integrator="dopri5") -> Simulation:
    sim = Simulation(two_particle_model(K, D, MASS, REST), integrator, dt, rtol=rtol, atol=atol)
    sim.reset(spring_start())
    return sim


def stretch(state) -> float:
    return state.x[1, 0] - state.x[0, 0] - REST


def test_dopri5_and_dop853_are_adaptive_and_the_fixed_step_methods_are_not():
    assert is_adaptive("dopri5") and DormandPrince.adaptive and is_adaptive("dop853") and Dop853.adaptive
    assert not any(is_adaptive(name) for name in ("explicit-euler", "midpoint", "rk4", "implicit-euler"))


@pytest.mark.parametrize("integrator", ["dopri5", "dop853"])
@pytest.mark.parametrize("tolerance", [1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8])
def test_achieved_error_tracks_the_requested_tolerance(integrator, tolerance):
    # dt = the whole run: the controller alone chooses the steps; the error is checked at four
    # landing times against the closed form, in units of the tolerance (the state is ~1 m, ~1 m/s)
    sim = spring_sim(2.0, tolerance, tolerance, integrator)
    worst = 0.0
    for _ in range(4):
        sim.advance(0.5)
        worst = max(worst, abs(stretch(sim.state) - stretch_exact(sim.time)))
    assert tolerance / 10 <= worst <= 10 * tolerance
    assert sim.time == 2.0


def one_step(h: float, rtol=1e-30, atol=1.0):
    """One dopri5 step of h on the spring: (its local error against the closed form, the
    embedded error estimate's RMS in m and m/s)."""
    integrator = DormandPrince(two_particle_model(K, D, MASS, REST), rtol=rtol, atol=atol)
    state = integrator.step(spring_start(), h)
    assert integrator.counters["steps"] == 1 and integrator.counters["rejected_steps"] == 0
    # with rtol ~ 0 and atol = 1, the error norm is the estimate's RMS in m and m/s
    return abs(stretch(state) - stretch_exact(h)), integrator.counters["last_error"]


def test_dop853_local_error_is_of_order_eight():
    errors = []
    for h in (0.08, 0.04):
        integrator = Dop853(two_particle_model(K, D, MASS, REST), rtol=1e-30, atol=1.0)
        state = integrator.step(spring_start(), h)
        errors.append(abs(stretch(state) - stretch_exact(h)))
    assert math.log2(errors[0] / errors[1]) == pytest.approx(9, abs=0.5)  # local: h^(8+1)


def test_embedded_pair_has_local_orders_five_and_four():
    # local error of the order-5 solution ~ h^6, of the order-4 one (the estimate) ~ h^5
    (e1, est1), (e2, est2), (e3, est3) = one_step(0.04), one_step(0.02), one_step(0.01)
    assert math.log2(est1 / est2) == pytest.approx(5, abs=0.3)
    assert math.log2(est2 / est3) == pytest.approx(5, abs=0.2)
    assert math.log2(e2 / e3) == pytest.approx(6, abs=0.3)
    assert e3 < est3 / 10  # the fifth-order solution kept is better than the estimate says


def test_dense_output_is_fourth_order_inside_the_step():
    worst = []
    for h in (0.005, 0.0025):
        integrator = DormandPrince(two_particle_model(K, D, MASS, REST), rtol=1e-30, atol=1.0)
        integrator.keep_dense = True
        end = integrator.step(spring_start(), h)
        assert np.array_equal(integrator.dense_output(0.0).x, spring_start().x)
        assert np.allclose(integrator.dense_output(h).x, end.x, rtol=0, atol=1e-15)
        worst.append(max(abs(stretch(integrator.dense_output(s * h)) - stretch_exact(s * h))
                         for s in np.linspace(0.0, 1.0, 21)))
    assert 4.0 < math.log2(worst[0] / worst[1]) < 6.5  # local error ~ h^5 (h^6 at the end)


def test_steps_land_exactly_on_the_requested_times():
    sim = spring_sim(0.01, 1e-6)
    sim.step(7)
    assert sim.time == pytest.approx(0.07, abs=1e-15) and sim.steps == 7
    sim.advance(0.0345)  # three steps of dt and a last one of 4.5 ms
    assert sim.time == pytest.approx(0.1045, abs=1e-15)
    assert abs(stretch(sim.state) - stretch_exact(sim.time)) < 1e-5


def test_landing_on_frames_keeps_the_controllers_step():
    # the same run in one go and in 19 frames, nine of them 1 us long: clipping a step to land
    # on a frame must not shrink the next one, so each frame costs at most one extra step
    # (growing back from 1 us by the controller's factor of at most 10 would cost three)
    whole = spring_sim(2.0, 1e-7)
    whole.advance(1.0)
    framed = spring_sim(2.0, 1e-7)
    for _ in range(9):
        framed.advance(0.1 - 1e-6)
        framed.advance(1e-6)
    framed.advance(1.0 - framed.time)
    assert framed.time == pytest.approx(1.0, abs=1e-14)
    assert framed.stats["steps"] <= whole.stats["steps"] + 19
    assert abs(stretch(framed.state) - stretch_exact(1.0)) < 1e-6


def test_a_too_large_first_step_is_rejected_and_counted():
    sim = spring_sim(1.0, 1e-8)  # 1 s is ~1.6 periods: the first trial must be rejected
    sim.advance(1.0)
    stats = sim.stats
    assert stats["rejected_steps"] >= 2 and stats["steps"] > 10
    assert stats["force_evaluations"] == 1 + 6 * (stats["steps"] + stats["rejected_steps"])  # FSAL
    assert 0 < stats["last_dt"] < 0.05
    assert abs(stretch(sim.state) - stretch_exact(1.0)) < 1e-7


def test_a_tolerance_that_cannot_be_met_stops_with_advice():
    sim = spring_sim(0.1, 1e-12)
    sim.integrator.min_step = 0.02  # a floor far above the ~1 ms steps 1e-12 needs
    with pytest.raises(SimulationDiverged) as caught:
        sim.advance(0.5)
    message = str(caught.value)
    assert "dopri5" in message and "below the 0.02 s floor" in message
    assert "solver.rtol" in message and "implicit-euler" in message
    assert np.isfinite(sim.state.x).all() and sim.time < 0.5


def test_stable_limit_of_dopri5_on_the_negative_real_axis():
    # |R(z)| <= 1 on [-3.3066, 0]: Hairer & Wanner's value for DOPRI5
    assert stable_dt_limit("dopri5", -1.0) == pytest.approx(3.3066, abs=2e-3)


def test_stability_polynomials_follow_from_the_tableaus():
    dopri5 = runge_kutta_polynomial(adaptive.A)
    z = np.linspace(-4.0, 1.0, 11) + 0.5j
    assert np.allclose(dopri5(z), STABILITY_POLYNOMIALS["dopri5"](z))
    # an order-8 method matches exp(z) to z^8; 12 stages: degree 12
    dop853 = runge_kutta_polynomial(dop853_tableau.ROWS).coef
    assert np.allclose(dop853[:9], [1 / math.factorial(k) for k in range(9)], rtol=1e-12)
    assert len(dop853) == 13 and not np.isclose(dop853[9], 1 / math.factorial(9))
    # DOP853's real stability interval is about twice dopri5's (for twice the stages)
    assert 6.0 < stable_dt_limit("dop853", -1.0) < 6.6


@pytest.mark.parametrize("integrator", ["dopri5", "dop853"])
def test_pins_and_the_hand_act_in_every_adaptive_step(integrator):
    from softbody_app.core import load_preset

    def held(name, dt):
        """A 3^3 cube pinned at one corner and pulled at the opposite one for 0.5 s."""
        scene = load_preset("plane").with_values({"body.n": 3, "solver.integrator": name,
                                                  "solver.dt": dt, "solver.rtol": 1e-7})
        sim = Simulation.from_scene(scene)
        sim.pin([0])
        start = sim.state.x[0].copy()
        sim.grab(26, sim.state.x[26] + np.array([0.0, 1.0, 0.0]), stiffness=2500.0, damping=50.0)
        sim.advance(0.5)
        assert np.array_equal(sim.state.x[0], start) and not sim.state.v[0].any()
        return sim

    adaptive = held(integrator, 0.01)
    fixed = held("rk4", 2.5e-4)  # the same forces: the same motion, to rk4's error
    assert np.abs(adaptive.state.x - fixed.state.x).max() < 1e-5
    assert adaptive.stats["steps"] >= 50 and adaptive.time == pytest.approx(0.5)
