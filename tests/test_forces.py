"""Spring and damper forces, spring energy and accelerations against direct evaluation."""
from __future__ import annotations

import numpy as np
import pytest

from core_helpers import two_particle_model
from softbody_app.core import Scene, State, build_model, energies
from softbody_app.core.explicit import Accelerations
from softbody_app.core.spring_forces import internal_forces, spring_energy


def perturbed_cube(seed=0, n=3, amplitude=0.15):
    """A small cube with mixed coefficients, positions jittered by ``amplitude`` spacings."""
    scene = Scene().with_values({
        "body.n": n, "body.rotation": 17.0,
        "springs.structural.stiffness": 2000.0, "springs.structural.damping": 60.0,
        "springs.shear.stiffness": 700.0, "springs.shear.damping": 5.0,
        "springs.bending.stiffness": 300.0, "springs.bending.damping": 20.0,
    })
    model = build_model(scene)
    rng = np.random.default_rng(seed)
    h = model.size / (n - 1)
    x = model.rest_positions + amplitude * h * rng.standard_normal(model.rest_positions.shape)
    v = rng.standard_normal(x.shape)
    return model, x, v


def potential(model, x):
    return spring_energy(x, model.spring_ends, model.rest_length, model.spring_stiffness)


def seed_forces(model, x, v):
    """The seed's formulas, one spring at a time (the slow, obvious reference)."""
    f = np.zeros_like(x)
    for (a, b), r, k, d in zip(model.spring_ends, model.rest_length, model.spring_stiffness,
                               model.spring_damping):
        delta = x[a] - x[b]
        length = np.linalg.norm(delta)
        u = delta / length
        fa = -k * (length - r) * u - d * ((v[a] - v[b]) @ u) * u
        f[a] += fa
        f[b] -= fa
    return f


def test_spring_force_is_minus_gradient_of_spring_energy():
    model, x, _ = perturbed_cube(seed=1)
    force = internal_forces(model, x, np.zeros_like(x))
    eps = 1e-6
    gradient = np.zeros_like(x)
    for i in range(x.shape[0]):
        for k in range(3):
            xp, xm = x.copy(), x.copy()
            xp[i, k] += eps
            xm[i, k] -= eps
            gradient[i, k] = (potential(model, xp) - potential(model, xm)) / (2 * eps)
    scale = np.abs(force).max()
    assert scale > 100.0  # the perturbation really stretches the springs
    assert np.abs(force + gradient).max() < 1e-6 * scale


def test_spring_energy_value():
    model, x, _ = perturbed_cube(seed=2)
    e = model.spring_ends
    stretch = np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1) - model.rest_length
    assert potential(model, x) == pytest.approx(0.5 * np.sum(model.spring_stiffness * stretch ** 2),
                                                rel=1e-12)
    assert potential(model, model.rest_positions) == pytest.approx(0.0, abs=1e-20)


def test_forces_match_seed_formulas_including_dampers():
    model, x, v = perturbed_cube(seed=3)
    f = internal_forces(model, x, v)
    reference = seed_forces(model, x, v)
    assert np.abs(f - reference).max() < 1e-9 * np.abs(reference).max()
    # the damper part alone: opposes the closing speed along the spring
    damper = f - internal_forces(model, x, np.zeros_like(v))
    spring_only = seed_forces(model, x, np.zeros_like(v))
    assert np.abs(damper - (reference - spring_only)).max() < 1e-9 * np.abs(damper).max()


def test_single_damper_force_direction_and_size():
    model = two_particle_model(stiffness=0.0, damping=4.0, mass=1.0, rest_length=1.0)
    x = np.array([[0.0, 0.0, 0.0], [0.6, 0.8, 0.0]])             # u = (a - b)/|a - b| = -(0.6, 0.8, 0)
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])             # b moves away along x
    f = internal_forces(model, x, v)
    closing = (v[0] - v[1]) @ (-x[1])                             # (va - vb) . u with |d| = 1
    fa = -4.0 * closing * (-x[1])
    assert np.allclose(f[0], fa) and np.allclose(f[1], -fa)
    assert np.allclose(f[0], [2.4 * 0.6, 2.4 * 0.8, 0.0])         # a is pulled after b


def test_internal_forces_sum_to_zero_and_exert_no_torque():
    model, x, v = perturbed_cube(seed=4, n=4)
    f = internal_forces(model, x, v)
    scale = np.abs(f).sum()
    assert np.abs(f.sum(axis=0)).max() < 1e-12 * scale
    torque = np.cross(x, f).sum(axis=0)                           # central forces: no net torque
    assert np.abs(torque).max() < 1e-12 * scale * np.abs(x).max()


def test_coincident_ends_give_finite_forces():
    model = two_particle_model(stiffness=2000.0, damping=60.0, mass=1.0, rest_length=0.5)
    x = np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    v = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    f = internal_forces(model, x, v)
    assert np.all(np.isfinite(f))
    assert np.allclose(f, 0.0)
    assert potential(model, x) == pytest.approx(0.5 * 2000.0 * 0.5 ** 2)
    a = Accelerations(model)(x, v)
    assert np.all(np.isfinite(a))


def test_accelerations_are_force_over_mass_plus_gravity():
    model, x, v = perturbed_cube(seed=5)
    scene = Scene().with_values({"body.n": 3, "body.mass": 2.5, "world.gravity": [1.0, -9.8, 0.5]})
    heavy = build_model(scene)
    a = Accelerations(heavy)(x, v)
    f = internal_forces(heavy, x, v)
    assert np.allclose(a, f / 2.5 + np.array([1.0, -9.8, 0.5]), rtol=1e-12, atol=1e-12)
    # at rest the lattice feels gravity alone
    a0 = Accelerations(heavy)(heavy.rest_positions, np.zeros_like(x))
    assert np.allclose(a0, [1.0, -9.8, 0.5], atol=1e-12)


def test_energies_formulas():
    model, x, v = perturbed_cube(seed=6)
    e = energies(model, State(x, v, 0.0))
    m = model.mass
    assert e["kinetic"] == pytest.approx(0.5 * np.sum(m * np.sum(v * v, axis=1)), rel=1e-12)
    assert e["gravity"] == pytest.approx(np.sum(m * 9.8 * x[:, 1]), rel=1e-12)   # m g y, g = 9.8 down
    assert e["spring"] == pytest.approx(potential(model, x), rel=1e-12)
    assert e["total"] == pytest.approx(e["kinetic"] + e["gravity"] + e["spring"], rel=1e-12)
