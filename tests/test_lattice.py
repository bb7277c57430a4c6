"""The cube's lattice: spring counts and pairs, rest lengths, placement, rotation, spin."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from softbody_app.core import SPRING_TYPES, Scene, build_model


def expected_counts(n: int) -> dict:
    """Spring counts by formula: structural 3 n^2 (n-1), shear 6 n (n-1)^2 + 4 (n-1)^3, bending 3 n^2 (n-2)."""
    return {
        "structural": 3 * n * n * (n - 1),
        "face": 6 * n * (n - 1) ** 2,
        "body": 4 * (n - 1) ** 3,
        "bending": 3 * n * n * (n - 2),
    }


def lattice_coords(n):
    return np.stack(np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 3)


def brute_force_pairs(n: int) -> dict:
    """Every unordered lattice pair, classified by its integer offset (independent of the core)."""
    coords = lattice_coords(n)
    index = {tuple(c): i for i, c in enumerate(coords)}
    pairs = {"structural": set(), "shear": set(), "bending": set()}
    for (i, a), (j, b) in itertools.combinations(enumerate(map(tuple, coords)), 2):
        d = np.abs(np.subtract(a, b))
        d2 = int(d @ d)
        if d2 == 1:
            pairs["structural"].add(frozenset((index[a], index[b])))
        elif d2 in (2, 3) and d.max() == 1:
            pairs["shear"].add(frozenset((index[a], index[b])))
        elif d2 == 4 and d.max() == 2:
            pairs["bending"].add(frozenset((index[a], index[b])))
    return pairs


def test_reference_cube_has_12876_springs():
    model = build_model(Scene())
    counts = {name: len(model.springs_of_type(name)) for name in SPRING_TYPES}
    assert counts == {"structural": 2700, "shear": 4860 + 2916, "bending": 2400}
    assert model.num_springs == 12876
    assert model.num_particles == 1000


@pytest.mark.parametrize("n", [2, 3, 4])
def test_spring_counts_match_formula(n):
    expected = expected_counts(n)
    model = build_model(Scene().with_values({"body.n": n}))
    assert len(model.springs_of_type("structural")) == expected["structural"]
    assert len(model.springs_of_type("shear")) == expected["face"] + expected["body"]
    assert len(model.springs_of_type("bending")) == expected["bending"]
    if n == 3:  # the numbers, not only the formula: 54 + (72 + 32) + 27
        assert model.num_springs == 54 + 104 + 27 == 185


def test_each_unordered_pair_once_and_exactly_the_lattice_neighbours():
    n = 3
    model = build_model(Scene().with_values({"body.n": n}))
    truth = brute_force_pairs(n)
    for name in SPRING_TYPES:
        ends = model.springs_of_type(name)
        as_sets = [frozenset(map(int, e)) for e in ends]
        assert all(len(s) == 2 for s in as_sets), f"{name}: a spring joins a particle to itself"
        assert len(as_sets) == len(set(as_sets)), f"{name}: a pair appears twice"
        assert set(as_sets) == truth[name]
    # no pair belongs to two types
    all_pairs = [frozenset(map(int, e)) for e in model.spring_ends]
    assert len(all_pairs) == len(set(all_pairs))


def test_rest_lengths_are_lattice_distances():
    size, n = 4.0, 10
    h = size / (n - 1)
    model = build_model(Scene().with_values({"body.rotation": 37.0}))
    for name, allowed in (("structural", [h]), ("shear", [h * math.sqrt(2), h * math.sqrt(3)]),
                          ("bending", [2 * h])):
        mask = model.spring_type == SPRING_TYPES.index(name)
        lengths = model.rest_length[mask]
        nearest = np.min([np.abs(lengths - a) for a in allowed], axis=0)
        assert nearest.max() < 1e-12
    shear = model.rest_length[model.spring_type == SPRING_TYPES.index("shear")]
    assert np.sum(np.isclose(shear, h * math.sqrt(2))) == 4860
    assert np.sum(np.isclose(shear, h * math.sqrt(3))) == 2916
    # rest length = the undeformed lattice length of every spring
    x = model.rest_positions
    d = np.linalg.norm(x[model.spring_ends[:, 0]] - x[model.spring_ends[:, 1]], axis=1)
    assert np.allclose(d, model.rest_length, rtol=0, atol=1e-12)


def test_spring_coefficients_per_type_and_zero_type_not_built():
    scene = Scene().with_values({
        "body.n": 4,
        "springs.structural.stiffness": 100.0, "springs.structural.damping": 1.0,
        "springs.shear.stiffness": 0.0, "springs.shear.damping": 0.0,
        "springs.bending.stiffness": 0.0, "springs.bending.damping": 7.0,
    })
    model = build_model(scene)
    counts = expected_counts(4)
    assert len(model.springs_of_type("shear")) == 0
    assert model.num_springs == counts["structural"] + counts["bending"]
    structural = model.spring_type == SPRING_TYPES.index("structural")
    bending = model.spring_type == SPRING_TYPES.index("bending")
    assert np.all(model.spring_stiffness[structural] == 100.0)
    assert np.all(model.spring_damping[structural] == 1.0)
    # K = 0 with D > 0 is a pure damper and is built
    assert np.all(model.spring_stiffness[bending] == 0.0)
    assert np.all(model.spring_damping[bending] == 7.0)

    none = build_model(Scene().with_values({"body.n": 3, **{
        f"springs.{t}.{c}": 0.0 for t in SPRING_TYPES for c in ("stiffness", "damping")}}))
    assert none.num_springs == 0
    assert none.spring_ends.shape == (0, 2)


def test_particle_placement_with_rotation():
    n, size, center, angle = 5, 3.0, np.array([1.0, 2.0, -0.5]), 30.0
    axis = np.array([1.0, 0.0, 1.0]) / math.sqrt(2)
    model = build_model(Scene().with_values({"body.n": n, "body.size": size, "body.center": list(center),
                                             "body.rotation": angle}))
    h = size / (n - 1)
    local = lattice_coords(n) * h - size / 2
    x = model.rest_positions
    # recover R from x - c = R local (least squares) and check it is the rotation asked for
    R_T, *_ = np.linalg.lstsq(local, x - center, rcond=None)
    R = R_T.T
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(R @ axis, axis, atol=1e-12)                          # axis fixed
    assert math.degrees(math.acos((np.trace(R) - 1) / 2)) == pytest.approx(angle, abs=1e-9)
    perpendicular = np.array([0.0, 1.0, 0.0])                               # right-handed sense
    assert np.cross(perpendicular, R @ perpendicular) @ axis > 0
    # particle (a, b, c) has flat index (a n + b) n + c and sits at c + R((a, b, c) h - L/2)
    assert np.allclose(x, center + local @ R.T, atol=1e-12)
    a, b, c = 3, 1, 4
    assert np.allclose(x[(a * n + b) * n + c], center + R @ (np.array([a, b, c]) * h - size / 2))
    assert np.allclose(x.mean(axis=0), center, atol=1e-12)                  # centre preserved
    structural = model.springs_of_type("structural")
    spacing = np.linalg.norm(x[structural[:, 0]] - x[structural[:, 1]], axis=1)
    assert np.allclose(spacing, h, atol=1e-12)
    assert np.allclose(model.mass, 1.0) and model.mass.shape == (n ** 3,)


def test_initial_velocity_is_translation_plus_spin_about_centre():
    v0, w, c = np.array([0.5, -1.0, 2.0]), np.array([1.0, 3.0, 0.5]), np.array([0.0, 9.0, 0.0])
    model = build_model(Scene().with_values({"body.n": 4, "body.velocity": list(v0),
                                             "body.angular_velocity": list(w), "body.rotation": 20.0}))
    x, v = model.rest_positions, model.initial_velocities
    expected = v0 + np.cross(w, x - c)
    assert np.allclose(v, expected, atol=1e-12)
    # spin about the centre adds no momentum: the mean velocity is v0
    assert np.allclose(v.mean(axis=0), v0, atol=1e-12)
    # and the rigid motion does not stretch any spring: d/dt |xa - xb|^2 = 0
    e = model.spring_ends
    rate = np.einsum("ij,ij->i", x[e[:, 0]] - x[e[:, 1]], v[e[:, 0]] - v[e[:, 1]])
    assert np.abs(rate).max() < 1e-12


@pytest.mark.parametrize("n", [2, 4])
def test_surface_quads_tile_the_boundary_and_face_outward(n):
    model = build_model(Scene().with_values({"body.n": n, "body.rotation": 45.0}))
    quads = model.surface_quads
    assert quads.shape == (6 * (n - 1) ** 2, 4)
    coords = lattice_coords(n)
    on_boundary = np.any((coords == 0) | (coords == n - 1), axis=1)
    assert set(np.unique(quads)) == set(np.flatnonzero(on_boundary))
    x = model.rest_positions
    p = x[quads]
    normal = np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 1])
    outward = np.einsum("ij,ij->i", normal, p.mean(axis=1) - x.mean(axis=0))
    assert np.all(outward > 0)
    # the quads close the surface: the divergence theorem gives the cube's volume L^3
    volume = np.sum(np.einsum("ij,ij->i", p.mean(axis=1), normal / 2)) / 3
    assert volume == pytest.approx(model.size ** 3, rel=1e-12)
