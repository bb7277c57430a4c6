"""Reused candidate pairs (core/body_pair_reuse.py) are exactly the grid's fresh answer.

The listing is padded wider and kept while no particle moves more than the slack from where
it ended; each call must still return exactly the pairs a fresh grid query returns (as
sets: the order is the listing's grid order), each once, and the same triangles near
another body.
"""
import numpy as np
import pytest

from contact_scenes import scene_of
from softbody_app.core import Simulation, build_model
from softbody_app.core.body_broadphase import BodyBroadPhase
from softbody_app.core.body_pair_reuse import ReusedPairs, fresh_pairs

TOLERANCE = 0.01  # m, the default contact tolerance


def _broad_phase(model):
    return BodyBroadPhase(model, points=np.arange(model.num_particles), self_contact=False)


def _sorted(points, triangles, first, second):
    order = np.lexsort((triangles, points))
    edge_order = np.lexsort((second, first))
    return points[order], triangles[order], first[edge_order], second[edge_order]


def _assert_same(reused, fresh_phase, x0, x1):
    raw = [a.copy() for a in reused.pairs(x0, x1, TOLERANCE)]
    # each point's pairs consecutive (the narrow phase picks among them), each edge's too
    assert np.all(np.diff(raw[0]) >= 0) and np.all(np.diff(raw[2]) >= 0)
    got = _sorted(*raw)
    near = np.sort(reused.near_triangles)
    want = fresh_pairs(fresh_phase, x0, x1, TOLERANCE)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
    np.testing.assert_array_equal(near, np.sort(fresh_phase.near_triangles))
    return got


@pytest.mark.parametrize("name, integrator, dt, steps", [
    ("stack-3", "explicit-euler", 0.001, 300),     # settling, then resting: few listings
    ("head-on-20", "explicit-euler", 0.001, 150),  # fast and crushed: a listing most steps
])
def test_reused_pairs_equal_a_fresh_query_every_step(name, integrator, dt, steps):
    sim = Simulation(build_model(scene_of(name, integrator, dt)), integrator, dt)
    model = sim.model
    reused = ReusedPairs(_broad_phase(model), 0.5 * TOLERANCE)
    fresh = _broad_phase(model)
    total = 0
    for _ in range(steps):
        x0 = sim.state.x.copy()
        sim.step(1)
        got = _assert_same(reused, fresh, x0, sim.state.x)
        total += got[0].size + got[2].size
    assert total > 0  # the bodies were in contact: pairs were compared
    if name == "stack-3":
        assert reused.listings < steps / 4


def test_moves_up_to_the_slack_keep_the_listing_and_its_answer_exact():
    """Every particle jittered by up to the slack along each axis (the bound the superset
    argument allows): no new listing, and still the fresh pairs."""
    integrator, dt = "explicit-euler", 0.001
    sim = Simulation(build_model(scene_of("stack-3", integrator, dt)), integrator, dt)
    sim.step(400)  # resting on each other
    slack = 0.5 * TOLERANCE
    reused = ReusedPairs(_broad_phase(sim.model), slack)
    fresh = _broad_phase(sim.model)
    rest = sim.state.x.copy()
    _assert_same(reused, fresh, rest, rest)
    rng = np.random.default_rng(7)
    compared = 0
    for _ in range(25):
        x0 = rest + rng.uniform(-slack, slack, rest.shape)
        x1 = rest + rng.uniform(-slack, slack, rest.shape)
        got = _assert_same(reused, fresh, x0, x1)
        compared += got[0].size + got[2].size
    assert reused.listings == 1
    assert compared > 0
    # a move beyond the slack lists again
    _assert_same(reused, fresh, rest, rest + np.array([2.0 * slack, 0.0, 0.0]))
    assert reused.listings == 2
