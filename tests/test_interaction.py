"""The user's hand in the core: pins hold exactly, a grabbed particle follows its target,
release keeps the velocity, and material changes keep the state (headless, no Qt)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from core_helpers import INTEGRATORS, resting_cube_scene, two_particle_model
from softbody_app.core import SceneError, Simulation, State, load_preset, scene_from_dict, scene_to_toml
from softbody_app.core.explicit import Accelerations
from softbody_app.core.grab import GrabSpring, default_grab_stiffness
from softbody_app.core.lattice import lattice_index
from softbody_app.core.scene import scene_to_dict

N = 10


def _sim(scene, name, dt):
    return Simulation.from_scene(scene.with_values({"solver.integrator": name, "solver.dt": dt}))


# --- pins --------------------------------------------------------------------------------
@pytest.mark.parametrize("name, dt", INTEGRATORS)
def test_pinned_corner_of_the_plane_preset_stays_within_1e_9_m_for_2_s(name, dt):
    corner = N ** 3 - 1
    scene = load_preset("plane").with_values({"body.pinned": [corner]})
    sim = _sim(scene, name, dt)
    start = sim.state.x[corner].copy()
    centre = sim.state.x.mean(axis=0)
    worst = 0.0
    for state in sim.steps_in_chunks(int(round(2.0 / dt)), max(1, int(round(0.02 / dt)))):
        worst = max(worst, float(np.abs(state.x[corner] - start).max()))
        assert not state.v[corner].any()
    assert worst <= 1e-9
    # the rest of the body did not stand still: it swung down from the pin
    assert np.linalg.norm(sim.state.x.mean(axis=0) - centre) > 0.5


def test_pins_are_scene_data_saved_with_it_and_checked():
    scene = load_preset("plane").with_values({"body.pinned": [7, 3, 3]})
    assert scene.body.pinned == (3, 7)
    text = scene_to_toml(scene)
    assert "pinned = [3, 7]" in text
    assert Simulation.from_scene(scene).pinned == [3, 7]
    with pytest.raises(SceneError, match=r"body.pinned: particle indices must be < n\^3 = 1000"):
        scene.with_values({"body.pinned": [1000]})
    with pytest.raises(SceneError, match="body.pinned: must be a list of particle indices"):
        scene.with_values({"body.pinned": [-1]})
    assert "pinned" not in scene_to_dict(load_preset("plane"))["body"]


def test_unpinned_particle_moves_again_and_pin_stops_it_at_once():
    sim = Simulation.from_scene(resting_cube_scene(4, gap=2.0))
    sim.step(50)
    moving = sim.state.v[0].copy()
    assert np.linalg.norm(moving) > 0.4  # g t = 0.49 m/s
    sim.pin([0])
    held = sim.state.x[0].copy()
    sim.step(100)
    assert np.array_equal(sim.state.x[0], held)
    sim.unpin([0])
    sim.step(100)
    assert sim.state.x[0, 1] < held[1] - 0.01  # falls again


# --- grab --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def resting_cube():
    """The default cube (n = 10) settled on the plane: its scene and resting state."""
    scene = resting_cube_scene(N, gap=0.01)
    sim = _sim(scene, "implicit-euler", 1 / 60)
    sim.advance(1.5)
    assert np.abs(sim.state.v).max() < 0.05  # at rest
    return scene, sim.state.copy()


def _top_centre():
    return int(lattice_index(N // 2, N - 1, N // 2, N))


#: at 1 ms the default hand is as stiff with every method (RK4 at its 2 ms would get a
#: quarter of it, k = m / (4 dt^2), and hang the cube 6 cm below)
GRAB_STEPS = (("explicit-euler", 0.001), ("midpoint", 0.001), ("rk4", 0.001), ("implicit-euler", 1 / 60))


@pytest.mark.parametrize("name, dt", GRAB_STEPS)
def test_grabbed_particle_pulled_1_m_up_ends_within_5_cm_of_its_target(resting_cube, name, dt):
    scene, rest = resting_cube
    sim = _sim(scene, name, dt)
    sim.reset(rest)
    p = _top_centre()
    target = rest.x[p] + [0.0, 1.0, 0.0]
    spring = sim.grab(p, target)
    assert spring.stiffness == default_grab_stiffness(1.0, dt, implicit=name == "implicit-euler") == 2.5e5
    sim.advance(2.0)
    x = sim.state.x
    assert np.linalg.norm(x[p] - target) < 0.05
    assert x[p, 1] - rest.x[p, 1] > 0.95        # it did rise the metre
    assert x[:, 1].mean() > rest.x[:, 1].mean()  # and lifted the body with it
    # the body hangs from the hand: the spring carries most of its 1000 kg's weight (87-89 %;
    # the bottom face still rests on the plane)
    weight = float(sim.model.mass.sum()) * 9.8
    assert spring.stiffness * np.linalg.norm(x[p] - target) > 0.6 * weight


@pytest.mark.parametrize("name, dt", INTEGRATORS)
def test_release_keeps_the_velocity_the_hand_gave(resting_cube, name, dt):
    """Drag at the hand's velocity w, let go: the particle leaves at about w, release does
    not touch the state, and the next step changes v by h a (continuous: -> 0 with h)."""
    scene, rest = resting_cube
    sim = _sim(scene, name, dt)
    sim.reset(rest)
    p = _top_centre()
    w = np.array([2.0, 3.0, 0.0])  # m/s
    sim.grab(p, rest.x[p])
    sim.move_grab(rest.x[p], velocity=w)
    sim.advance(0.5)
    before = sim.state
    # it moves with the hand, lagging a little as it drags the 1000 kg body along
    assert np.linalg.norm(before.v[p] - w) < 0.25 * np.linalg.norm(w)
    sim.release()
    assert sim.state is before and sim.grabbed is None
    accel = Accelerations(sim.model)(before.x, before.v)[p]  # springs and gravity, no hand
    sim.step(1)
    jump = np.linalg.norm(sim.state.v[p] - before.v[p])
    assert jump <= 1.5 * dt * np.linalg.norm(accel) + 1e-12


@pytest.mark.parametrize("name, dt", INTEGRATORS)
def test_the_hand_glides_only_for_its_horizon_then_holds(resting_cube, name, dt):
    """A move with velocity w and glide g puts the hand at p + w min(t, g): a long stall
    before the next move (the GUI stepping 0.25 s in one frame) leaves the target one glide
    past the move, not w * 0.25 s, and the particle settles there, at rest with the hand."""
    scene, rest = resting_cube
    sim = _sim(scene, name, dt)
    sim.reset(rest)
    p = _top_centre()
    w, glide = np.array([0.0, 30.0, 0.0]), 0.015  # a flick, one mouse interval
    sim.grab(p, rest.x[p])
    sim.move_grab(rest.x[p], velocity=w, glide=glide)
    sim.advance(0.25)
    spring = sim.grab_spring
    np.testing.assert_allclose(spring.position, rest.x[p] + w * glide, atol=1e-12)
    assert not spring.hand_velocity.any()  # the damper now pulls toward rest, not along w
    # the particle is near the held target (within the 1000 kg body's sag), not 7.5 m up
    assert np.linalg.norm(sim.state.x[p] - spring.position) < 0.3
    with pytest.raises(ValueError, match="glide must be a number >= 0"):
        sim.move_grab(rest.x[p], velocity=w, glide=-1.0)


def test_a_scheduled_release_lets_go_at_the_step_nearest_its_time(resting_cube):
    """release(after=s) holds on for s of simulated time and lets go inside one long advance
    (a slow GUI frame), at the step nearest the time: the particle then flies freely."""
    scene, rest = resting_cube
    sim = _sim(scene, "explicit-euler", 1e-3)
    sim.reset(rest)
    p = _top_centre()
    sim.grab(p, rest.x[p])
    sim.move_grab(rest.x[p], velocity=[0.0, 5.0, 0.0], glide=0.05)  # still moving at 40 ms
    sim.advance(0.01)
    sim.release(after=0.0304)
    assert sim.grabbed == p and sim.release_time == pytest.approx(0.0404 + rest.t)
    released_at = None
    for _ in range(100):  # 0.1 s in one go, as a frame that caught up would step
        sim.step(1)
        if released_at is None and sim.grabbed is None:
            released_at = sim.state.t - rest.t
    assert released_at == pytest.approx(0.041, abs=1e-9)  # the step starting at 40 ms
    assert sim.release_time is None
    release = sim.last_release  # recorded as the hand opened, not when the caller looked
    assert release.particle == p and release.time == pytest.approx(0.040 + rest.t, abs=1e-9)
    assert release.velocity[1] > 2.5  # on its way up with the 5 m/s hand, lagging the body
    sim.grab(p, sim.state.x[p])
    sim.release(after=1.0)
    sim.grab(p, sim.state.x[p])  # a new grab cancels the old hand's pending release
    sim.advance(1.1)
    assert sim.grabbed == p
    with pytest.raises(ValueError, match="after: must be a number >= 0"):
        sim.release(after=-0.1)


def test_release_jump_halves_with_the_step():
    """Continuity: the velocity change across the release step is O(h)."""
    jumps = []
    for dt in (0.001, 0.0005):
        sim = Simulation.from_scene(resting_cube_scene(4, gap=0.01).with_values({"solver.dt": dt}))
        sim.grab(0, sim.state.x[0] + [0.0, 0.5, 0.0], stiffness=2e4)
        sim.advance(0.3)
        v = sim.state.v[0].copy()
        sim.release()
        sim.step(1)
        jumps.append(np.linalg.norm(sim.state.v[0] - v))
    assert jumps[0] / jumps[1] == pytest.approx(2.0, rel=0.1)


def test_a_default_hand_follows_the_rule_when_dt_or_the_integrator_changes():
    sim = Simulation.from_scene(resting_cube_scene(3).with_values(
        {"solver.integrator": "implicit-euler", "solver.dt": 1 / 60}))
    spring = sim.grab(0, sim.state.x[0])
    assert spring.stiffness == 2.5e5  # implicit: h = min(dt, 1 ms)
    sim.set_integrator("rk4")
    sim.dt = 0.002
    sim.step(1)
    assert spring.stiffness == pytest.approx(0.25 / 0.002 ** 2)
    assert spring.damping == pytest.approx((spring.stiffness * 1.0) ** 0.5)
    given = sim.grab(0, sim.state.x[0], stiffness=1e3)
    sim.dt = 0.001
    sim.step(1)
    assert given.stiffness == 1e3  # a stiffness the caller chose stays


def test_grab_term_gradient_and_hessian_match_finite_differences():
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=(5, 3))
    x = x0 + 0.1 * rng.normal(size=(5, 3))
    h = 0.01
    spring = GrabSpring(2, [0.3, -0.2, 0.5], stiffness=700.0, damping=40.0, velocity=[1.0, 0.0, -2.0])
    grad = np.zeros_like(x)
    value = spring.add_incremental(x, x0, h, grad)
    assert value == pytest.approx(spring.incremental_value(x, x0, h))
    eps = 1e-6
    for i in range(5):
        for c in range(3):
            xp, xm = x.copy(), x.copy()
            xp[i, c] += eps
            xm[i, c] -= eps
            fd = (spring.incremental_value(xp, x0, h) - spring.incremental_value(xm, x0, h)) / (2 * eps)
            assert grad[i, c] == pytest.approx(fd, rel=1e-6, abs=1e-9)
            gp, gm = np.zeros_like(x), np.zeros_like(x)
            spring.add_incremental(xp, x0, h, gp)
            spring.add_incremental(xm, x0, h, gm)
            column = (gp - gm) / (2 * eps)
            expected = np.zeros_like(x)
            if i == 2:
                expected[2, c] = spring.incremental_hessian(h)
            np.testing.assert_allclose(column, expected, atol=1e-5)
    # the explicit force is minus the potential's gradient plus the damper's
    v = rng.normal(size=(5, 3))
    np.testing.assert_allclose(spring.force(x, v), -spring.gradient(x) - 40.0 * (v[2] - spring.velocity))


def test_implicit_hessian_includes_the_grab_block():
    sim = Simulation.from_scene(resting_cube_scene(3).with_values({"solver.integrator": "implicit-euler"}))
    h = 0.01
    plain = sim.integrator.hessian(sim.state.x, h).toarray()
    sim.grab(4, [0.0, 5.0, 0.0], stiffness=1e4, damping=30.0)
    grabbed = sim.integrator.hessian(sim.state.x, h).toarray()
    difference = grabbed - plain
    expected = np.zeros_like(difference)
    expected[12:15, 12:15] = (h * h * 1e4 + h * 30.0) * np.eye(3)
    np.testing.assert_allclose(difference, expected, atol=1e-9)


def test_grab_rejects_bad_input_with_the_field_named():
    sim = Simulation.from_scene(resting_cube_scene(3))
    with pytest.raises(ValueError, match=r"particle: must be an integer in \[0, 26\]"):
        sim.grab(27, [0, 0, 0])
    with pytest.raises(ValueError, match="target: must be 3 finite numbers"):
        sim.grab(0, [0, np.nan, 0])
    with pytest.raises(ValueError, match="stiffness: must be a number > 0"):
        sim.grab(0, [0, 0, 0], stiffness=-1.0)
    with pytest.raises(ValueError, match="move_grab: no particle is grabbed"):
        sim.move_grab([0, 0, 0])


# --- live material -----------------------------------------------------------------------
def _crossing_period(times, values):
    """Mean period (s) from the upward zero crossings, linearly interpolated."""
    s = np.asarray(values)
    up = np.flatnonzero((s[:-1] < 0.0) & (s[1:] >= 0.0))
    t = np.asarray(times)
    crossings = t[up] - s[up] * (t[up + 1] - t[up]) / (s[up + 1] - s[up])
    return float(np.mean(np.diff(crossings)))


def test_stiffness_change_keeps_state_bit_for_bit_and_sets_the_new_frequency():
    mass, rest, k_old, k_new = 1.0, 1.0, 50.0, 200.0
    sim = Simulation(two_particle_model(k_old, 0.0, mass, rest), "rk4", 1e-3)
    sim.reset(State(np.array([[-0.1, 0.0, 0.0], [rest + 0.1, 0.0, 0.0]]), np.zeros((2, 3)), 0.0))

    def record(duration):
        times, stretch = [], []
        for state in sim.steps_in_chunks(int(round(duration / sim.dt)), 1):
            times.append(state.t)
            stretch.append(state.x[1, 0] - state.x[0, 0] - rest)
        return times, stretch

    before = _crossing_period(*record(2.05))
    assert before == pytest.approx(2 * math.pi / math.sqrt(2 * k_old / mass), rel=1e-3)
    state = sim.state
    x, v, t = state.x.copy(), state.v.copy(), state.t
    sim.set_material(stiffness=k_new)
    assert sim.state is state
    assert np.array_equal(sim.state.x, x) and np.array_equal(sim.state.v, v) and sim.time == t
    assert sim.material_changes == [t]
    after = _crossing_period(*record(2.0))
    assert after == pytest.approx(2 * math.pi / math.sqrt(2 * k_new / mass), rel=1e-3)


@pytest.mark.parametrize("name, dt", INTEGRATORS)
def test_material_change_keeps_the_state_with_every_integrator(name, dt):
    scene = resting_cube_scene(4, gap=0.5).with_values({"body.pinned": [63]})
    sim = _sim(scene, name, dt)
    sim.grab(0, sim.state.x[0] + [0.0, 0.3, 0.0])
    sim.step(10)
    state = sim.state
    x, v = state.x.copy(), state.v.copy()
    sim.set_material(stiffness={"shear": 500.0}, damping=20.0, mass=2.0, friction=0.5, restitution=0.3)
    assert np.array_equal(sim.state.x, x) and np.array_equal(sim.state.v, v)
    m = sim.model
    assert set(m.spring_stiffness[m.spring_type == 1]) == {500.0}
    assert set(m.spring_stiffness[m.spring_type == 0]) == {2000.0} and set(m.spring_damping) == {20.0}
    assert set(m.mass) == {2.0} and (m.contact.friction, m.contact.restitution) == (0.5, 0.3)
    assert sim.pinned == [63] and sim.grabbed == 0
    assert sim.integrator.model is m and sim.integrator.grab is sim.grab_spring
    sim.step(10)  # and it runs on


@pytest.mark.parametrize("name", ["explicit-euler", "midpoint", "rk4"])
def test_after_a_material_change_the_run_is_a_fresh_run_of_the_new_material(name):
    """The changed model is the one the new values build: from the same state, a simulation
    built from the changed scene takes the same steps bit for bit."""
    scene = resting_cube_scene(4, gap=0.5).with_values({"solver.integrator": name})
    sim = Simulation.from_scene(scene)
    sim.step(300)  # falling onto the plane
    sim.set_material(stiffness={"structural": 3000.0, "shear": 1500.0}, damping=10.0, mass=2.0,
                     friction=0.5, restitution=0.4)
    fresh = Simulation.from_scene(scene.with_values({
        "springs.structural.stiffness": 3000.0, "springs.shear.stiffness": 1500.0,
        "springs.structural.damping": 10.0, "springs.shear.damping": 10.0,
        "springs.bending.damping": 10.0, "body.mass": 2.0, "contact.friction": 0.5,
        "contact.restitution": 0.4}))
    fresh.reset(sim.state)
    lowest = np.inf
    for state, other in zip(sim.steps_in_chunks(400, 10), fresh.steps_in_chunks(400, 10)):
        assert np.array_equal(state.x, other.x) and np.array_equal(state.v, other.v)
        lowest = min(lowest, float(state.x[:, 1].min()))
    assert lowest < -0.98  # through the landing: contact used the new friction and restitution


def test_set_material_rejects_bad_values_and_missing_springs():
    scene = scene_from_dict({"body": {"n": 3}, "springs": {"bending": {"stiffness": 0.0, "damping": 0.0}}})
    sim = Simulation.from_scene(scene)
    with pytest.raises(ValueError, match="restitution: must be a number in \\[0, 1\\]"):
        sim.set_material(restitution=2.0)
    with pytest.raises(ValueError, match="mass: must be a number > 0"):
        sim.set_material(mass=0.0)
    with pytest.raises(ValueError, match="spring_stiffness.bending: the model has no bending springs"):
        sim.set_material(stiffness={"bending": 10.0})
    assert sim.material_changes == []
