"""The body-contact broad phase finds exactly the pairs whose swept boxes come within pad.

Checked against an all-pairs numpy reference (independent of the grid): the same set of
(point, triangle) and (edge, edge) pairs, each once, never two of the same body unless
self-contact is on, and then never a pair sharing a vertex, also when bodies move fast
within the step (swept boxes) and when the grid must grow its buffers.
"""
from __future__ import annotations

import numpy as np
import pytest

from softbody_app.core import build_model, scene_from_dict
from softbody_app.core.body_broadphase import BodyBroadPhase


def all_pairs(model, x0, x1, pad, self_contact=False):
    """Every (point, triangle) pair of different bodies whose swept boxes come within pad
    (self_contact: also of one body, the point not a vertex of the triangle)."""
    points, triangles = model.boundary_particles, model.surface_triangles
    lo_p = np.minimum(x0[points], x1[points])
    hi_p = np.maximum(x0[points], x1[points])
    corners = np.concatenate([x0[triangles], x1[triangles]], axis=1)
    lo_t = corners.min(axis=1) - pad
    hi_t = corners.max(axis=1) + pad
    overlap = np.all((lo_t[None] <= hi_p[:, None]) & (hi_t[None] >= lo_p[:, None]), axis=2)
    other = model.body[points][:, None] != model.triangle_body[None]
    if self_contact:
        other |= ~np.any(points[:, None, None] == triangles[None], axis=2)
    i, t = np.nonzero(overlap & other)
    return set(zip(points[i].tolist(), t.tolist()))


def all_edge_pairs(model, x0, x1, pad, self_contact=False):
    """Every unordered (edge, edge) pair of different bodies (self_contact: or of one body,
    sharing no vertex) whose swept boxes come within pad, as (lower, higher) indices."""
    edges = model.surface_edges
    corners = np.concatenate([x0[edges], x1[edges]], axis=1)
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    overlap = np.all((lo[:, None] - pad <= hi[None]) & (hi[:, None] + pad >= lo[None]), axis=2)
    other = model.edge_body[:, None] != model.edge_body[None]
    if self_contact:
        other |= ~np.any(edges[:, None, :, None] == edges[None, :, None, :], axis=(2, 3))
    e, f = np.nonzero(np.triu(overlap & other, k=1))
    return set(zip(e.tolist(), f.tolist()))


def cubes(*placements, n=6, self_contact=False):
    """A model of cubes of n^3 particles placed at (centre, rotation in degrees), no colliders."""
    return build_model(scene_from_dict({
        "colliders": [], "body_contact": {"self_contact": self_contact},
        "bodies": [{"shape": "cube", "n": n, "center": list(c), "rotation": r} for c, r in placements]}))


def test_surface_edges_are_the_unique_sorted_triangle_edges():
    model = cubes(((0.0, 1.0, 0.0), 0.0), ((4.0, 1.0, 0.0), 30.0), n=4)
    edges = model.surface_edges
    assert edges.dtype == np.int64 and np.all(edges[:, 0] < edges[:, 1])
    assert len({tuple(e) for e in edges.tolist()}) == len(edges)
    t = model.surface_triangles
    from_triangles = {tuple(sorted(p)) for tri in t.tolist() for p in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0]))}
    assert from_triangles == {tuple(e) for e in edges.tolist()}
    # a closed triangulated surface: Euler's V - E + F = 2 per body, every edge in two triangles
    for b in range(2):
        vertices = np.unique(t[model.triangle_body == b])
        faces = int(np.sum(model.triangle_body == b))
        assert vertices.size - int(np.sum(model.edge_body == b)) + faces == 2
    np.testing.assert_array_equal(model.edge_body, model.body[edges[:, 0]])
    np.testing.assert_array_equal(model.edge_body, model.body[edges[:, 1]])


def test_self_contact_is_on_by_default_and_a_scene_turns_it_off():
    on = build_model(scene_from_dict({"bodies": [{"shape": "cube", "n": 3}]}))
    off = cubes(((0.0, 1.0, 0.0), 0.0), n=3)
    assert on.self_contact is True and off.self_contact is False
    assert BodyBroadPhase(on).self_contact and not BodyBroadPhase(off).self_contact


@pytest.mark.parametrize("placements", [
    (((0.0, 1.0, 0.0), 0.0), ((0.0, 5.0, 0.0), 0.0)),            # stacked face to face
    (((0.0, 1.0, 0.0), 0.0), ((0.3, 4.5, 0.2), 25.0)),           # overlapping, tilted
    (((0.0, 1.0, 0.0), 0.0), ((4.0, 1.0, 0.0), 10.0), ((2.0, 4.9, 0.0), 0.0)),  # three
    (((0.0, 1.0, 0.0), 0.0), ((20.0, 1.0, 0.0), 0.0)),           # far apart: no pair
])
def test_candidates_are_exactly_the_overlapping_swept_boxes(placements):
    model = cubes(*placements)
    broad = BodyBroadPhase(model)
    rng = np.random.default_rng(1)
    for step in range(5):
        x0 = model.rest_positions + 0.02 * rng.standard_normal(model.rest_positions.shape)
        x1 = x0 + 0.1 * step * rng.standard_normal(x0.shape)
        pad = 0.01 * step
        points, triangles = broad.candidates(x0, x1, pad)
        found = list(zip(points.tolist(), triangles.tolist()))
        assert len(found) == len(set(found))  # each pair once
        assert set(found) == all_pairs(model, x0, x1, pad)
        assert np.all(model.body[points] != model.triangle_body[triangles])
    if placements[-1][0][0] == 20.0:
        assert len(found) == 0


@pytest.mark.parametrize("self_contact", [False, True])
@pytest.mark.parametrize("placements", [
    (((0.0, 1.0, 0.0), 0.0), ((0.0, 5.0, 0.0), 0.0)),            # stacked face to face
    (((0.0, 1.0, 0.0), 0.0), ((0.3, 4.5, 0.2), 25.0)),           # overlapping, tilted
    (((0.0, 1.0, 0.0), 0.0), ((4.0, 1.0, 0.0), 10.0), ((2.0, 4.9, 0.0), 0.0)),  # three
    (((0.0, 1.0, 0.0), 0.0), ((20.0, 1.0, 0.0), 0.0)),           # far apart
    (((0.0, 1.0, 0.0), 15.0),),                                  # one body
])
def test_edge_and_self_candidates_are_exactly_the_overlapping_swept_boxes(placements, self_contact):
    model = cubes(*placements, n=5, self_contact=self_contact)
    broad = BodyBroadPhase(model)
    rng = np.random.default_rng(7)
    for step in range(5):
        # a crumpled start and a fast swept motion: boxes of every size and direction
        x0 = model.rest_positions + 0.05 * step * rng.standard_normal(model.rest_positions.shape)
        x1 = x0 + 0.2 * step * rng.standard_normal(x0.shape)
        pad = 0.02 * step
        first, second = broad.edge_candidates(x0, x1, pad)
        found = list(zip(first.tolist(), second.tolist()))
        assert len(found) == len(set(found))               # each unordered pair once ...
        assert np.all(first < second)                      # ... as (lower, higher)
        assert set(found) == all_edge_pairs(model, x0, x1, pad, self_contact)
        e, f = model.surface_edges[first], model.surface_edges[second]
        same = model.edge_body[first] == model.edge_body[second]
        shares = np.any(e[:, :, None] == f[:, None, :], axis=(1, 2))
        assert not np.any(same & shares)                   # never a pair sharing a vertex
        assert self_contact or not np.any(same)
        points, triangles = broad.candidates(x0, x1, pad)
        pairs = list(zip(points.tolist(), triangles.tolist()))
        assert len(pairs) == len(set(pairs))
        assert set(pairs) == all_pairs(model, x0, x1, pad, self_contact)
        assert not np.any(model.surface_triangles[triangles] == points[:, None])
        if self_contact and step:
            assert np.any(same) and np.any(model.body[points] == model.triangle_body[triangles])
    if len(placements) == 1 and not self_contact:
        assert len(found) == 0 and len(pairs) == 0


def test_two_edges_crossing_within_one_step_are_a_candidate():
    """The top cube's bottom edge sweeps at 50 m/s through the bottom cube's top edge."""
    model = cubes(((0.0, 1.0, 0.0), 0.0), ((0.0, 8.0, 0.0), 0.0), n=3)
    broad = BodyBroadPhase(model)
    x0 = model.rest_positions.copy()
    edges = model.surface_edges
    lower = np.flatnonzero((model.edge_body == 0) & np.all(np.isclose(x0[edges, 1], 3.0), axis=1)
                           & np.all(np.isclose(x0[edges, 0], 0.0), axis=1))[0]  # along z at x = 0
    upper = np.flatnonzero((model.edge_body == 1) & np.all(np.isclose(x0[edges, 1], 6.0), axis=1)
                           & np.all(np.isclose(x0[edges, 2], 0.0), axis=1))
    upper = upper[np.argmax(np.ptp(x0[edges[upper], 0], axis=1))]  # along x at z = 0
    x1 = x0.copy()
    assert np.ptp(x0[edges[lower], 2]) > 0 and np.ptp(x0[edges[upper], 0]) > 0
    x1[model.body == 1, 1] -= 3.5                          # from 3 m above to 0.5 m below
    first, second = broad.edge_candidates(x0, x1, 0.0)
    assert (min(lower, upper), max(lower, upper)) in set(zip(first.tolist(), second.tolist()))


def test_a_point_crossing_a_face_within_one_step_is_a_candidate():
    """A 50 m/s point passes from 0.1 m above the bottom cube to 0.4 m inside it in 10 ms."""
    model = cubes(((0.0, 1.0, 0.0), 0.0), ((0.0, 8.0, 0.0), 0.0))
    broad = BodyBroadPhase(model)
    x0 = model.rest_positions.copy()
    top = model.bodies[1]
    lowest = top.start + np.argmin(x0[top.start:top.stop, 1])
    x0[lowest] = [0.1, 3.1, 0.1]  # the bottom cube's top face is y = 3
    x1 = x0.copy()
    x1[lowest, 1] = 2.6
    points, triangles = broad.candidates(x0, x1, 0.0)
    hits = triangles[points == lowest]
    assert hits.size > 0
    # one of them is the top-face triangle below it (its three vertices at y = 3)
    assert np.any(np.all(np.isclose(x0[model.surface_triangles[hits], 1], 3.0), axis=1))


@pytest.mark.parametrize("self_contact", [False, True])
def test_buffers_grow_when_every_point_overlaps_many_triangles(self_contact):
    """Two coincident cubes: every boundary point meets many triangles, more than the buffers."""
    model = cubes(((0.0, 1.0, 0.0), 0.0), ((0.0, 1.0, 0.0), 0.0), n=4, self_contact=self_contact)
    broad = BodyBroadPhase(model)
    x0 = model.rest_positions
    x1 = x0 + 1.0  # long swept boxes: each covers several cells
    points, triangles = broad.candidates(x0, x1, 0.5)
    assert set(zip(points.tolist(), triangles.tolist())) == all_pairs(model, x0, x1, 0.5, self_contact)
    assert len(points) > 4 * model.boundary_particles.size
    first, second = broad.edge_candidates(x0, x1, 0.5)
    assert set(zip(first.tolist(), second.tolist())) == all_edge_pairs(model, x0, x1, 0.5, self_contact)
    assert len(first) > 2 * len(model.surface_edges)
