"""Swept body contact of the explicit methods: time of impact, impulses, the hard scenes.

Penetration is judged by ``contact_scenes`` (winding numbers about the deformed surfaces,
points along every surface edge included), never by the solver's own distances.
"""
from __future__ import annotations

import numpy as np
import pytest

from contact_scenes import TOLERANCE, deepest_inside, scene_of
from core_helpers import EXPLICIT
from softbody_app.core import Simulation, build_model
from softbody_app.core import body_contact
from softbody_app.core.energy import energies
from softbody_app.core.swept_contact import (edge_edge_impact, point_triangle_impact,
                                             unit_interval_roots)

GAP = body_contact.GAP


# --- time of impact -----------------------------------------------------------------------
@pytest.mark.parametrize("roots", [(0.2, 0.5, 0.9), (0.1, 0.1 + 1e-7, 0.7), (0.3, 1.5, -2.0),
                                   (0.0, 0.5, 3.0)])
def test_unit_interval_roots_finds_every_root_of_a_cubic(roots):
    scale = 7.3  # any leading coefficient
    a, b, c = roots
    c3 = scale
    c2 = -scale * (a + b + c)
    c1 = scale * (a * b + b * c + a * c)
    c0 = -scale * a * b * c
    out = np.empty(3)
    found = unit_interval_roots(c0, c1, c2, c3, out)
    expected = sorted(r for r in roots if 0.0 <= r <= 1.0)
    assert found == len(expected)
    np.testing.assert_allclose(out[:found], expected, atol=1e-12)


def test_point_meets_a_moving_triangle_at_the_analytic_time():
    """A point falls at 30 m/s onto a triangle rising at 10 m/s, 0.2 m apart: t = 0.2/40 s."""
    dt = 0.01
    x0 = np.array([[0.2, 0.2, 0.2], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    velocity = np.array([[0.0, 0.0, -30.0]] + [[0.0, 0.0, 10.0]] * 3)
    # the triangle tilts a little as it rises: its normal changes over the step
    velocity[2, 2] += 2.0
    x1 = x0 + dt * velocity
    t, n0, n1, n2, wa, wb, wc = point_triangle_impact(x0, x1, 0, 1, 2, 3, GAP, np.empty(3),
                                                      np.empty((4, 3)))
    at = x0 + t * (x1 - x0)
    normal = np.cross(at[2] - at[1], at[3] - at[1])
    assert np.dot(at[0] - at[1], normal) == pytest.approx(0.0, abs=1e-12)  # coplanar
    assert 0.0 < t < 1.0 and n2 > 0.99  # the outward normal (counter-clockwise: +z)
    np.testing.assert_allclose(wa * at[1] + wb * at[2] + wc * at[3], at[0], atol=1e-9)
    # untilted, the time is exactly the gap over the closing speed
    x1[2, 2] = x1[1, 2]
    t = point_triangle_impact(x0, x1, 0, 1, 2, 3, GAP, np.empty(3), np.empty((4, 3)))[0]
    assert t * dt == pytest.approx(0.2 / 40.0, rel=1e-12)


def test_a_point_leaving_through_a_face_or_passing_beside_it_is_no_impact():
    x0 = np.array([[0.2, 0.2, -0.1], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    x1 = x0.copy()
    x1[0, 2] = 0.1  # from behind (inside) to in front: it leaves
    scratch = (np.empty(3), np.empty((4, 3)))
    assert point_triangle_impact(x0, x1, 0, 1, 2, 3, GAP, *scratch)[0] == -1.0
    x0[0], x1[0] = [0.8, 0.8, 0.1], [0.8, 0.8, -0.1]  # through the plane, beside the triangle
    assert point_triangle_impact(x0, x1, 0, 1, 2, 3, GAP, *scratch)[0] == -1.0
    x0[0], x1[0] = [0.2, 0.2, 0.1], [0.2, 0.2, -0.1]  # and the same entering: an impact
    assert point_triangle_impact(x0, x1, 0, 1, 2, 3, GAP, *scratch)[0] == pytest.approx(0.5)


def test_crossing_edges_meet_at_the_analytic_time_and_closest_points():
    """Edge along x falls at 20 m/s onto an edge along y 0.1 m below: t = 0.1/20 s, at the middle."""
    dt = 0.01
    x0 = np.array([[-1.0, 0.25, 0.1], [1.0, 0.25, 0.1], [-0.5, -1.0, 0.0], [-0.5, 1.0, 0.0]])
    x1 = x0.copy()
    x1[:2, 2] -= 20.0 * dt
    # the first edge's body above (its faces look down), the second's below (faces look up)
    sides = np.full((4, 3), -1, dtype=np.int64)
    t, n0, n1, n2, s, r = edge_edge_impact(x0, x1, 0, 1, 2, 3, sides, GAP, np.empty(3),
                                           np.empty((4, 3)))
    assert t * dt == pytest.approx(0.1 / 20.0, rel=1e-12)
    assert s == pytest.approx(0.25) and r == pytest.approx(0.625)
    assert n2 == pytest.approx(1.0)  # from the lower edge to the upper one: the start side
    x1[:2, 2] = x0[:2, 2] + 0.05  # moving apart: no impact
    assert edge_edge_impact(x0, x1, 0, 1, 2, 3, sides, GAP, np.empty(3), np.empty((4, 3)))[0] == -1.0


# --- the hard scenes ----------------------------------------------------------------------
#: simulated time (s) that covers each impact and its rebound
DURATION = {"crossing-boxes": 0.6, "edge-on-face": 0.8, "head-on-20": 0.2, "head-on-50": 0.15,
            "plate-20": 0.15}
#: s, how often the inside checks run: three times as often as the 30 frames a second saved
CHECK_EVERY = 0.01


def _run(name, integrator, dt, watch=None, check=True):
    """Steps the scene; returns the deepest point inside another body at any check (m)."""
    model = build_model(scene_of(name, integrator, dt, DURATION[name]))
    sim = Simulation(model, integrator, dt)
    every = max(1, int(round(CHECK_EVERY / dt)))
    deepest = 0.0
    for step in range(int(round(DURATION[name] / dt))):
        sim.step(1)
        if watch is not None:
            watch(model, sim)
        if check and step % every == every - 1:
            deepest = max(deepest, deepest_inside(model, sim.state.x))
    return deepest, sim


@pytest.mark.parametrize("integrator,dt", EXPLICIT)
@pytest.mark.parametrize("name", sorted(DURATION))
def test_no_point_or_edge_ends_inside_another_body(name, integrator, dt):
    deepest, sim = _run(name, integrator, dt)
    assert sim.integrator.body_contact is not None
    assert deepest <= TOLERANCE, f"{name}: {deepest * 1e3:.1f} mm inside"


@pytest.mark.parametrize("integrator,dt", EXPLICIT)
@pytest.mark.parametrize("name", ["plate-20", "head-on-50"])
def test_contact_never_adds_energy(name, integrator, dt, monkeypatch):
    """The total energy of the state after the body contact is never above before it."""
    resolve = body_contact.BodyContact.resolve
    gains, impacts = [], []

    def recorded(self, x0, v0, x, v, dt, pinned=None):
        state = type("S", (), {"x": x, "v": v})
        before = energies(self.model, state)["total"]
        count = resolve(self, x0, v0, x, v, dt, pinned)
        gains.append(energies(self.model, state)["total"] - before)
        impacts.append(count)
        return count

    monkeypatch.setattr(body_contact.BodyContact, "resolve", recorded)
    model = build_model(scene_of(name, integrator, dt, DURATION[name]))
    sim = Simulation(model, integrator, dt)
    start = energies(model, sim.state)["total"]
    sim.step(int(round(DURATION[name] / dt)))
    assert sum(impacts) > 0
    assert max(gains) <= 1e-6 * abs(start), max(gains)
    assert energies(model, sim.state)["total"] <= start


@pytest.mark.parametrize("integrator,dt", EXPLICIT)
def test_every_impulse_and_impact_zone_keeps_the_momentum(integrator, dt):
    """Head on at 50 m/s in empty space (impact zones included): total momentum stays zero."""
    worst, zones = [0.0], [0]

    def watch(model, sim):
        p = (model.mass[:, None] * sim.state.v).sum(axis=0)
        worst[0] = max(worst[0], float(np.abs(p).max()))
        zones[0] = max(zones[0], sim.integrator.body_contact.zone_particles)

    _run("head-on-50", integrator, dt, watch, check=False)
    scale = 1000.0 * 25.0 * 2  # kg m/s, each body's momentum in magnitude
    assert zones[0] > 0  # the fail-safe acted
    assert worst[0] <= 1e-9 * scale
