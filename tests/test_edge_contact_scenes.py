"""Edge contact and self-contact under implicit Euler at its default 1/60 s, judged by checks
written independently of the solver: ``contact_scenes.deepest_inside`` (winding numbers, and
points along every edge) at every step for the issue's scenes where edges meet, total
momentum in a free edge-on-edge collision, and, for a body folding onto itself, a
segment-triangle crossing test of its own surface (Moller-Trumbore, numpy) at every step."""
from __future__ import annotations

import tomllib

import numpy as np
import pytest

from contact_scenes import EMPTY_SPACE, TOLERANCE, box, deepest_inside, scene_of
from softbody_app.core import scene_from_dict
from softbody_app.core.implicit_euler import ImplicitEuler
from softbody_app.core.model import build_model
from softbody_app.core.simulation import Simulation

DT = 1 / 60


def _run(model, duration, check=deepest_inside):
    """States of implicit Euler at DT over ``duration`` and the worst ``check`` of any step."""
    solver = ImplicitEuler(model)
    state = model.initial_state()
    worst = 0.0
    for _ in range(round(duration / DT)):
        state = solver.step(state, DT)
        worst = max(worst, check(model, state.x))
    return state, worst


def _kinetic(model, v):
    return 0.5 * float((model.mass[:, None] * v * v).sum())


def _centre(model, x, body):
    return x[model.body == body].mean(axis=0)


@pytest.mark.slow
def test_crossing_boxes_come_to_rest_on_each_other_with_no_edge_through():
    """Two long thin boxes dropped crosswise ridge on ridge (only edges meet): before edge
    contact the upper one passed through the lower (an edge 19 cm deep)."""
    model = build_model(scene_of("crossing-boxes", "implicit-euler", DT))
    state, worst = _run(model, 2.5)
    assert worst <= TOLERANCE
    lower, upper = _centre(model, state.x, 0), _centre(model, state.x, 1)
    assert upper[1] - lower[1] > 0.15            # resting on it, not through it (0.4 m boxes)
    drop = model.bodies[1].mass * 9.8 * 0.7      # J: the upper box's ridge falls 0.73 m
    assert _kinetic(model, state.v) < 1e-4 * drop  # at rest


@pytest.mark.slow
def test_a_cube_edge_dropped_on_a_box_face_stays_out_and_rests():
    model = build_model(scene_of("edge-on-face", "implicit-euler", DT))
    state, worst = _run(model, 2.0)
    assert worst <= TOLERANCE
    plate_top = state.x[model.body == 0, 1].max()  # its rim: the cube sits in a dent
    assert _centre(model, state.x, 1)[1] > plate_top + 0.4   # on the box (a 1 m cube), not in it
    drop = model.bodies[1].mass * 9.8 * 1.29     # J: the cube's edge falls 1.29 m
    assert _kinetic(model, state.v) < 1e-4 * drop


@pytest.mark.slow
@pytest.mark.parametrize("name, duration", [("head-on-50", 0.4), ("plate-20", 0.3)])
def test_fast_impacts_put_no_particle_and_no_edge_inside(name, duration):
    """50 m/s closing head on (n = 10 cubes), and a cube at 20 m/s onto a 2 cm plate."""
    model = build_model(scene_of(name, "implicit-euler", DT))
    state, worst = _run(model, duration)
    assert worst <= TOLERANCE
    if name == "plate-20":  # stopped by the plate, not through it
        assert state.x[model.body == 1, 1].min() > state.x[model.body == 0, 1].min()


def test_free_edge_on_edge_collision_conserves_momentum_and_rebounds():
    """The crossing boxes thrown ridge against ridge in empty space at 3 m/s each: total
    momentum is kept to round-off through the collision and the boxes come apart."""
    text = (EMPTY_SPACE
            + box((0.0, -0.35, 0.0), (12, 3, 3), (4.0, 0.4, 0.4), velocity=(0.0, 3.0, 0.0),
                  rotation=45.0, axis=(1, 0, 0))
            + box((0.3, 0.35, 0.1), (3, 3, 12), (0.4, 0.4, 4.0), velocity=(0.0, -3.0, 0.0),
                  rotation=45.0, axis=(0, 0, 1))
            + "\n[body_contact]\nrestitution = 0.5\nfriction = 0.3\n")
    model = build_model(scene_from_dict(tomllib.loads(text)))
    momentum = lambda v: (model.mass[:, None] * v).sum(axis=0)  # noqa: E731
    p0 = momentum(model.initial_velocities)
    scale = float((model.mass * np.linalg.norm(model.initial_velocities, axis=1)).sum())
    solver = ImplicitEuler(model)
    state = model.initial_state()
    worst = 0.0
    for _ in range(30):
        state = solver.step(state, DT)
        worst = max(worst, deepest_inside(model, state.x))
        np.testing.assert_allclose(momentum(state.v), p0, atol=1e-9 * scale)
    assert worst <= TOLERANCE
    assert solver._bodies.counters["edge_candidates"] > 0
    vy = [float(state.v[model.body == b, 1].mean()) for b in range(2)]
    assert vy[0] < -0.3 and vy[1] > 0.3           # they rebounded (were +3 and -3 m/s)


# --- self-contact ------------------------------------------------------------------------------

def self_crossings(model, x) -> int:
    """How many (surface edge, surface triangle) pairs of one body, sharing no vertex, cross:
    the segment passes through the triangle (Moller-Trumbore).  A surface that does not
    pass through itself has none."""
    edges, triangles = model.surface_edges, model.surface_triangles
    p, q = x[edges[:, 0]][:, None], x[edges[:, 1]][:, None]
    v0, v1, v2 = (x[triangles[:, k]][None] for k in range(3))
    d, e1, e2 = q - p, v1 - v0, v2 - v0
    h = np.cross(d, e2)
    det = np.einsum("etk,etk->et", e1, h)
    ok = np.abs(det) > 1e-14
    f = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p - v0
    u = f * np.einsum("etk,etk->et", s, h)
    r = np.cross(s, e1)
    v = f * np.einsum("etk,etk->et", d, r)
    t = f * np.einsum("etk,etk->et", e2, r)
    hit = ok & (u > 0) & (v > 0) & (u + v < 1) & (t > 0) & (t < 1)
    shared = np.any(edges[:, None, :, None] == triangles[None, :, None, :], axis=(2, 3))
    same = model.edge_body[:, None] == model.triangle_body[None]
    return int(np.sum(hit & ~shared & same))


def folding_sheet(self_contact: bool) -> str:
    """A 3 m x 6 cm x 45 cm sheet (25 x 2 x 4 particles) held at its middle by pins: its two
    halves swing down and meet below the pins (without self-contact they pass through)."""
    springs = "".join(f"[bodies.springs.{kind}]\nstiffness = {k}\ndamping = {d}\n"
                      for kind, k, d in (("structural", 2000.0, 0.5), ("shear", 2000.0, 0.5),
                                         ("bending", 100.0, 0.1)))
    middle = list(range(12 * 8, 13 * 8))  # the 8 particles of lattice column x = 0
    return f"""
colliders = []
[solver]
integrator = "implicit-euler"
dt = {DT!r}
[[bodies]]
shape = "box"
dims = [25, 2, 4]
size = [3.0, 0.06, 0.45]
mass = 0.05
pinned = {middle}
{springs}
[body_contact]
self_contact = {"true" if self_contact else "false"}
friction = 0.0
"""


@pytest.mark.slow
@pytest.mark.parametrize("self_contact", [True, False])
def test_a_folding_sheet_never_passes_through_itself_with_self_contact(self_contact):
    sim = Simulation.from_scene(scene_from_dict(tomllib.loads(folding_sheet(self_contact))))
    model = sim.model
    assert model.self_contact is self_contact
    worst = 0
    ends = np.abs(model.rest_positions[:, 0]) > 1.49
    closest = np.inf
    for _ in range(66):  # 1.1 s: the halves meet at about 0.65 s
        state = sim.step(1)
        worst = max(worst, self_crossings(model, state.x))
        left, right = (state.x[ends & (np.sign(model.rest_positions[:, 0]) == s), 0].mean() for s in (-1, 1))
        closest = min(closest, right - left)
    if self_contact:
        assert worst == 0
        assert 0.0 < closest < 0.4   # the halves did meet (their ends came within 0.4 m)
    else:
        assert worst > 0             # the same fold passes through itself without it
        assert closest < 0.0         # the ends swapped sides
