"""Collider contact on the drawn surface of sphere and mesh bodies (``core.surface_contact``).

The checks read the drawn vertices W x (the body's embedding, not the solver's collision
vertices) and compare them with the plane analytically: its signed distance.  With contact
on the lattice particles alone the sphere's drawn surface rested 0.39 m inside the plane and
the gummy star's 0.18 m (docs/contact.md, "Contact on the drawn surface").
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import softbody_app.meshes  # noqa: F401  (installs the mesh reader for the star)
from softbody_app.core import Simulation, build_model, load_preset, scene_from_dict
from softbody_app.core import surface_contact
from softbody_app.core.surface_contact import SurfaceContact, _spread

#: m: the contact tolerance, the deepest a drawn vertex may lie inside the plane
TOLERANCE = 0.01
#: each integrator at its default dt
DEFAULT_DT = (("explicit-euler", 1e-3), ("midpoint", 1e-3), ("rk4", 2e-3), ("implicit-euler", 1 / 60))


def sphere_scene(integrator, dt):
    """The jelly ball (r = 2 m, default spacing r / 4.5) just touching the plane y = -1."""
    return scene_from_dict({
        "bodies": [{"shape": "sphere", "radius": 2.0, "center": [0.0, 1.0, 0.0], "density": 15.625,
                    "youngs_modulus": 32906.25, "damping_ratio": 0.54}],
        "colliders": [{"type": "plane"}],
        "solver": {"integrator": integrator, "dt": dt, "duration": 1.0}})


def drawn_gaps(model, x) -> np.ndarray:
    """Signed distances (m) of every drawn vertex to the first collider."""
    points = np.concatenate([b.embedding.positions(x) for b in model.bodies if b.embedding is not None])
    return model.colliders[0].signed_distance(points)


def deepest_over_run(model, integrator, dt, duration, every=0.05):
    sim = Simulation(model, integrator, dt)
    deepest = 0.0
    for _ in range(int(round(duration / every))):
        sim.advance(every)
        deepest = max(deepest, float(-drawn_gaps(model, sim.state.x).min()))
    return deepest, sim


def test_a_vertex_change_spreads_with_the_vertex_effective_mass():
    model = build_model(sphere_scene("explicit-euler", 1e-3))
    contact = SurfaceContact(model)
    rng = np.random.default_rng(3)
    for j in rng.choice(contact.num_vertices, 5, replace=False):
        dv = rng.normal(size=3)
        v = np.zeros((model.num_particles, 3))
        _spread(contact.cells, contact.weights, contact.inv_mass, contact.effective_mass, j, *dv, v)
        m_v = contact.effective_mass[j]
        # the vertex moves by exactly dv, the particles take the impulse m_v dv in total and
        # the kinetic energy of a particle of mass m_v at the vertex
        assert np.allclose(contact.positions(v)[j], dv, atol=1e-12)
        assert np.allclose((model.mass[:, None] * v).sum(axis=0), m_v * dv, atol=1e-12)
        energy = 0.5 * float((model.mass * (v ** 2).sum(axis=1)).sum())
        assert energy == pytest.approx(0.5 * m_v * float(dv @ dv), rel=1e-12)
        w = contact.weights[j]
        assert m_v == pytest.approx(1.0 / float((w ** 2 / model.mass[contact.cells[j]]).sum()), rel=1e-12)


@pytest.mark.parametrize("integrator,dt", DEFAULT_DT)
def test_resting_sphere_keeps_its_drawn_surface_out_of_the_plane(integrator, dt):
    model = build_model(sphere_scene(integrator, dt))
    deepest, sim = deepest_over_run(model, integrator, dt, 1.5)
    assert deepest <= TOLERANCE
    # it rests on its drawn surface: the lattice hull stays clear of the plane
    assert model.colliders[0].signed_distance(sim.state.x).min() > 0.03
    assert drawn_gaps(model, sim.state.x).min() < 1e-3  # and it does touch it


def star_scene():
    """The gummy-star preset, lowered so that its lowest drawn vertex starts 2 cm above the plane."""
    scene = load_preset("gummy-star")
    model = build_model(scene)
    low = float(drawn_gaps(model, model.rest_positions).min())
    body = dataclasses.replace(scene.bodies[0], center=(0.0, scene.bodies[0].center[1] - low + 0.02, 0.0))
    return dataclasses.replace(scene, bodies=(body,))


#: the star's lattice (K = 900 N/m on 0.12 kg particles) limits the explicit methods below
#: their default dt whatever the contact (it diverges in free flight): each at a stable dt
STAR_DT = (("implicit-euler", 1 / 60), ("explicit-euler", 5e-4), ("midpoint", 5e-4), ("rk4", 7e-4))


@pytest.mark.parametrize("integrator,dt", STAR_DT)
def test_gummy_star_rests_on_its_drawn_surface(integrator, dt):
    model = build_model(star_scene())
    deepest, sim = deepest_over_run(model, integrator, dt, 1.5)
    assert deepest <= TOLERANCE
    assert drawn_gaps(model, sim.state.x).min() < 1e-3


def test_bodies_without_a_drawn_surface_have_no_collision_vertices():
    cube = build_model(scene_from_dict({"colliders": [{"type": "plane"}]}))
    assert all(b.embedding is None for b in cube.bodies)
    assert surface_contact.for_model(cube) is None
    assert Simulation(cube, "explicit-euler", 1e-3).integrator.surface is None



def test_implicit_contact_springs_gradient_and_hessian_match_finite_differences():
    from softbody_app.core.implicit_body_contacts import pair_matrix

    model = build_model(sphere_scene("implicit-euler", 1 / 60))
    penalty = surface_contact.SurfacePenalty(model, SurfaceContact(model))
    rng = np.random.default_rng(7)
    x = model.rest_positions - [0.0, 0.05, 0.0] + 1e-3 * rng.normal(size=model.rest_positions.shape)
    x0 = x.copy()
    grad = np.zeros_like(x)
    energy = penalty.add_energy(x, x0, grad)
    ends, weights, blocks = penalty.pairs(np.zeros((model.num_particles, 6)))
    assert len(ends) > 5 and energy > 0.0  # some vertices are pressed in
    # E = sum c_v phi_v^2 / 2 over the vertices below the plane y = -1
    phi = drawn_gaps(model, x)
    c = surface_contact.PENALTY_RATIO * SurfaceContact(model).effective_mass
    assert energy == pytest.approx(0.5 * float((c * np.minimum(phi, 0.0) ** 2).sum()), rel=1e-12)
    direction = rng.normal(size=x.shape)
    eps = 1e-7  # no vertex crosses the plane within it: E is exactly quadratic there
    up, down = np.zeros_like(x), np.zeros_like(x)
    e_up = penalty.add_energy(x + eps * direction, x0, up)
    e_down = penalty.add_energy(x - eps * direction, x0, down)
    assert (e_up - e_down) / (2 * eps) == pytest.approx(float((grad * direction).sum()), rel=1e-6)
    hessian_direction = pair_matrix(ends, weights, blocks, model.num_particles) @ direction.ravel()
    assert np.allclose(hessian_direction, ((up - down) / (2 * eps)).ravel(), rtol=1e-5, atol=1e-6 * np.abs(hessian_direction).max())
    # and the solver's matrix-free product of the 8-particle pairs is that matrix
    from softbody_app.core.pcg import pair_product

    product = np.zeros_like(x)
    pair_product(ends, weights, blocks, direction, product)
    assert np.allclose(product.ravel(), hessian_direction, rtol=1e-12, atol=1e-9 * np.abs(hessian_direction).max())
