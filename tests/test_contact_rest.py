"""Every integrator comes to rest, and at the right place (issue 20).

The place: a flat cube on a frictionless plane settles to the static equilibrium of its springs
and gravity, computed here independently (scipy's L-BFGS-B on the spring + gravity potential,
the plane as a bound), within 1 % of its sag.  Before contact was part of every stage, midpoint
sagged 1.8 mm (at 1 ms) and RK4 3.4 mm (at 2 ms) more than the 34.4 mm equilibrium, and the
plane preset kept 4.7e-3 J (midpoint) and 9.5e-3 J (RK4) of kinetic energy at 14 s.

Implicit Euler is checked at the scene's dt (1 ms) and at a display frame (1/60 s).  Its
resting floor is the Newton tolerance (1e-4 m/s of unbalanced velocity per particle): a
resting cube keeps a limit cycle of about 1e-7 to 5e-5 J (docs/implicit-contact.md).
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from core_helpers import EXPLICIT, PLANE_HEIGHT, center_of_mass, resting_cube_scene

#: (name, dt, s to settle): implicit Euler at the scene's dt and at a display frame; at 1 ms
#: the cube has settled (kinetic energy 9e-8 J) by 3 s, and each second costs 2.5 s of test
SETTLING = tuple((name, dt, 4.0) for name, dt in EXPLICIT) + (
    ("implicit-euler", 1 / 60, 4.0), ("implicit-euler", 0.001, 3.0))
#: every integrator at its default dt, implicit Euler also at a display frame
AT_DEFAULT_DT = EXPLICIT + (("implicit-euler", 0.001), ("implicit-euler", 1 / 60))
from softbody_app.core import Simulation, build_model, load_preset


def static_equilibrium(model) -> np.ndarray:
    """Positions (N, 3) minimising sum K (l - r)^2 / 2 + m g y with every y above the plane."""
    a, b = model.spring_ends[:, 0], model.spring_ends[:, 1]
    k, r, m = model.spring_stiffness, model.rest_length, model.mass
    g = -model.gravity[1]

    def energy(flat):
        x = flat.reshape(-1, 3)
        d = x[a] - x[b]
        length = np.linalg.norm(d, axis=1)
        stretch = length - r
        force = (k * stretch / length)[:, None] * d        # dE/dx_a
        grad = np.zeros_like(x)
        np.add.at(grad, a, force)
        np.add.at(grad, b, -force)
        grad[:, 1] += m * g
        return 0.5 * np.sum(k * stretch ** 2) + g * np.sum(m * x[:, 1]), grad.ravel()

    x0 = model.rest_positions.copy()
    bounds = [(None, None), (PLANE_HEIGHT, None), (None, None)] * model.num_particles
    result = minimize(energy, x0.ravel(), jac=True, method="L-BFGS-B", bounds=bounds,
                      options={"maxiter": 20000, "maxcor": 30, "ftol": 1e-15, "gtol": 1e-9})
    assert result.success or "ABNORMAL" not in result.message, result.message
    return result.x.reshape(-1, 3)


@pytest.fixture(scope="module")
def flat_cube():
    """The default 10^3 cube, flat, its bottom face on the frictionless plane, and its equilibrium."""
    scene = resting_cube_scene(10, gap=0.0, **{"contact.friction": 0.0})
    model = build_model(scene)
    x = static_equilibrium(model)
    return scene, model, x


def sag(model, x) -> float:
    """How far (m) the top face has come down from the undeformed cube's (resting on the plane)."""
    rest = model.rest_positions[:, 1]
    top = rest > rest.max() - 1e-9
    return PLANE_HEIGHT + model.size - x[top, 1].mean()


def test_the_independent_equilibrium_is_the_issues_34_mm(flat_cube):
    _, model, x = flat_cube
    assert sag(model, x) == pytest.approx(0.0344, abs=0.0005)
    assert x[:, 1].min() == pytest.approx(PLANE_HEIGHT, abs=1e-9)   # it rests on the plane


@pytest.mark.parametrize("name, dt, duration", SETTLING)
def test_resting_cube_sags_to_its_static_equilibrium(flat_cube, name, dt, duration):
    scene, model, x_eq = flat_cube
    sim = Simulation(model, name, dt)
    sim.advance(duration)
    assert sim.energies()["kinetic"] < 1e-6                        # J: settled
    expected = sag(model, x_eq)
    assert sag(model, sim.state.x) == pytest.approx(expected, rel=0.01)
    # particle by particle, not only on average (up to the free horizontal drift of a frictionless body)
    drift = center_of_mass(model, sim.state.x) - center_of_mass(model, x_eq)
    drift[1] = 0.0
    assert np.abs(sim.state.x - drift - x_eq).max() < 0.01 * expected


@pytest.mark.parametrize("name, dt", AT_DEFAULT_DT)
def test_plane_preset_comes_to_rest_by_14_s(name, dt):
    sim = Simulation.from_scene(load_preset("plane"))
    sim.set_integrator(name)
    sim.dt = dt
    sim.advance(14.0)
    # J (the drop released ~8e4 J); implicit Euler measured 3.5e-5 (1 ms) and 1.9e-5 (1/60 s)
    assert sim.energies()["kinetic"] < 1e-4
    assert sim.max_penetration() == 0.0
