"""The body-contact broad phase finds exactly the pairs whose swept boxes come within pad.

Checked against an all-pairs numpy reference (independent of the grid): the same set of
(point, triangle) pairs, each once, never two of the same body, also when bodies move fast
within the step (swept boxes) and when the grid must grow its buffers.
"""
from __future__ import annotations

import numpy as np
import pytest

from body_helpers import concatenate
from core_helpers import cube_scene
from softbody_app.core.body_broadphase import BodyBroadPhase


def all_pairs(model, x0, x1, pad):
    """Every (point, triangle) pair of different bodies whose swept boxes come within pad."""
    points, triangles = model.boundary_particles, model.surface_triangles
    lo_p = np.minimum(x0[points], x1[points])
    hi_p = np.maximum(x0[points], x1[points])
    corners = np.concatenate([x0[triangles], x1[triangles]], axis=1)
    lo_t = corners.min(axis=1) - pad
    hi_t = corners.max(axis=1) + pad
    overlap = np.all((lo_t[None] <= hi_p[:, None]) & (hi_t[None] >= lo_p[:, None]), axis=2)
    overlap &= model.body[points][:, None] != model.triangle_body[None]
    i, t = np.nonzero(overlap)
    return set(zip(points[i].tolist(), t.tolist()))


def cubes(*placements, n=6):
    return concatenate([cube_scene(n, **{"body.center": list(c), "body.rotation": r})
                        for c, r in placements])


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


def test_buffers_grow_when_every_point_overlaps_many_triangles():
    """Two coincident cubes: every boundary point meets many triangles, more than the buffers."""
    model = cubes(((0.0, 1.0, 0.0), 0.0), ((0.0, 1.0, 0.0), 0.0), n=4)
    broad = BodyBroadPhase(model)
    x0 = model.rest_positions
    x1 = x0 + 1.0  # long swept boxes: each covers several cells
    points, triangles = broad.candidates(x0, x1, 0.5)
    assert set(zip(points.tolist(), triangles.tolist())) == all_pairs(model, x0, x1, 0.5)
    assert len(points) > 4 * model.boundary_particles.size
