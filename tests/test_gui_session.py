"""The GUI's Qt-free controller: frame stepping, live vs rebuilding changes, divergence."""
import numpy as np
import pytest

from softbody_app.core import Simulation, load_preset
from softbody_app.gui.energy_history import EnergyHistory
from softbody_app.gui.session import Session


@pytest.fixture
def scene():
    return load_preset("plane").with_values({"body.n": 4})


class FakeClock:
    """Wall time that advances only when told to (no timed tests)."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_step_frame_takes_exactly_steps_per_frame_steps(scene):
    session = Session(scene)
    session.realtime = False
    session.steps_per_frame = 7
    assert session.step_frame() == 7
    reference = Simulation.from_scene(scene)
    reference.step(7)
    assert session.time == pytest.approx(7 * scene.solver.dt, rel=1e-12)
    np.testing.assert_array_equal(session.state.x, reference.state.x)
    np.testing.assert_array_equal(session.state.v, reference.state.v)


def test_paused_session_does_not_advance(scene):
    session = Session(scene)
    assert session.advance_frame() == 0
    assert session.time == 0.0


def test_realtime_mode_keeps_simulated_time_equal_to_wall_time(scene):
    clock = FakeClock()
    session = Session(scene, clock=clock, step_budget=1.0)
    session.play()
    frames = 90
    for _ in range(frames + 1):  # the first frame only starts the wall clock
        session.advance_frame()
        clock.now += 1 / 60
    # 1.5 s of wall time at dt = 1 ms: 1500 steps (+1 measuring step), to within one step
    assert abs(session.sim.steps - 1 - 1500) <= 1


def test_realtime_steps_are_capped_by_the_compute_budget(scene):
    session = Session(scene, step_budget=0.010)
    session.seconds_per_step = 0.002  # a slow machine: 2 ms per step
    assert session.max_steps_in_budget() == 5
    # a 60 Hz frame asks for 16 steps of 1 ms; 5 fit in the 10 ms budget, the debt is dropped
    assert session.frame_steps(1 / 60) == 5
    assert session.frame_steps(0.0) == 0
    # a slow 0.1 s frame (slow drawing) may spend half its period, 50 ms: 25 of 100 steps
    assert session.frame_steps(0.1) == 25
    # a 5 s stall is not replayed: it owes at most MAX_CATCH_UP = 0.25 s (250 steps) and may
    # spend at most MAX_STEP_BUDGET = 0.1 s of compute on them: 50 steps
    assert session.frame_steps(5.0) == 50


def test_dt_and_integrator_apply_live_without_a_new_model(scene):
    session = Session(scene)
    session.realtime = False
    session.step_frame()
    t, model = session.time, session.model
    session.change({"solver.dt": 0.0005})
    session.change({"solver.integrator": "rk4"})
    assert session.model is model and session.sim.model is model
    assert session.time == t
    assert session.sim.dt == 0.0005 and session.sim.integrator_name == "rk4"
    session.step_frame()
    assert session.time == pytest.approx(t + 8 * 0.0005, rel=1e-12)


@pytest.mark.parametrize("terrain, kinds", [("sphere", ("sphere",)), ("bowl", ("bowl",)),
                                            ("tilted-plane", ("plane",)), ("none", ())])
def test_terrain_change_builds_a_new_model_and_restarts(scene, terrain, kinds):
    session = Session(scene)
    session.step_frame()
    old = session.model
    message = session.set_terrain(terrain)
    assert "new model" in message
    assert session.model is not old
    assert tuple(c.kind for c in session.model.colliders) == kinds
    assert session.time == 0.0


def test_one_k_for_all_spring_types(scene):
    session = Session(scene)
    session.set_all_springs(stiffness=500.0, damping=7.0)
    assert np.all(session.model.spring_stiffness == 500.0)
    assert np.all(session.model.spring_damping == 7.0)


def test_reset_restores_the_initial_state(scene):
    session = Session(scene)
    session.realtime = False
    for _ in range(5):
        session.step_frame()
    assert not np.array_equal(session.state.x, session.model.rest_positions)
    session.reset()
    assert session.time == 0.0
    np.testing.assert_array_equal(session.state.x, session.model.rest_positions)
    np.testing.assert_array_equal(session.state.v, session.model.initial_velocities)
    assert len(session.history) == 1


def test_divergence_pauses_keeps_a_finite_state_and_the_suggested_dt_runs(scene):
    session = Session(scene.with_values({"solver.dt": 0.01}))
    limit = session.stable_dt_limit()
    assert 0.01 > 2 * limit  # far above the explicit Euler limit
    session.realtime = False
    session.play()
    for _ in range(200):
        session.advance_frame()
        if session.divergence:
            break
    assert session.divergence is not None and not session.running
    assert np.isfinite(session.state.x).all() and np.isfinite(session.state.v).all()
    assert session.divergence.suggested_dt < limit
    session.apply_suggested_dt()
    assert session.running and session.time == 0.0 and session.sim.dt < limit
    for _ in range(125):  # 1000 steps: about 1.6 s, through the landing
        session.advance_frame()
    assert session.divergence is None
    assert session.time > 1.0


def test_energy_history_ring_buffer_keeps_the_newest_in_order():
    history = EnergyHistory(capacity=4)
    for i in range(6):
        history.append(float(i), {"kinetic": i, "spring": 2 * i, "gravity": -i, "total": 2 * i})
    data = history.arrays()
    np.testing.assert_array_equal(data["time"], [2, 3, 4, 5])
    np.testing.assert_array_equal(data["spring"], [4, 6, 8, 10])
    assert history.latest()["time"] == 5.0


def test_energy_history_records_total_energy_of_the_run(scene):
    session = Session(scene.with_values({"colliders": []}))  # free fall: no contact losses
    session.realtime = False
    for _ in range(10):
        session.step_frame()
    data = session.history.arrays()
    assert len(data["time"]) == 11
    np.testing.assert_allclose(data["total"], data["kinetic"] + data["spring"] + data["gravity"])
    # explicit Euler at 1 ms in free fall: total energy drifts by well under 1 %
    assert abs(data["total"][-1] - data["total"][0]) < 0.01 * abs(data["total"][0])


def test_a_long_frame_is_sampled_every_10_ms_and_matches_free_fall(scene):
    session = Session(scene.with_values({"colliders": [], "body.rotation": 0.0}))
    session.realtime = False
    session.steps_per_frame = 100  # 0.1 s in one frame
    session.step_frame()
    data = session.history.arrays()
    np.testing.assert_allclose(data["time"], np.arange(11) * 0.01, atol=1e-12)
    # rigid free fall from rest (springs stay at rest length): v = g t for every particle,
    # exactly under explicit Euler, so kinetic energy = 1/2 M (g t)^2 with M = 64 kg
    np.testing.assert_allclose(data["kinetic"], 0.5 * 64 * (9.8 * data["time"]) ** 2, rtol=1e-9,
                               atol=1e-9)


def test_tolerances_apply_live_to_the_adaptive_integrator():
    from softbody_app.core.errors import SceneError

    # the free, spinning cube: its springs work from the start, so the tolerance matters
    session = Session(load_preset("free").with_values({"body.n": 4, "solver.integrator": "dopri5",
                                                       "solver.dt": 0.01}))
    session.step_frame()
    before = session.sim.stats
    session.change({"solver.rtol": 1e-3, "solver.atol": [1e-4, 1e-2]})
    integrator = session.sim.integrator
    assert (integrator.rtol, integrator.atol_x, integrator.atol_v) == (1e-3, 1e-4, 1e-2)
    assert session.sim.stats["steps"] == before["steps"]  # the same run goes on
    with pytest.raises(SceneError, match="solver.rtol"):
        session.change({"solver.rtol": "tight"})
    assert integrator.rtol == 1e-3
    session.change({"solver.atol": None})  # an emptied field: rtol's value again
    assert (integrator.atol_x, integrator.atol_v) == (1e-3, 1e-3)
    # a tighter tolerance costs more steps over the same simulated time
    session.change({"solver.rtol": 1e-8, "solver.atol": 1e-8})
    steps = session.sim.stats["steps"]
    t = session.time
    session.sim.advance(0.2)
    tight = session.sim.stats["steps"] - steps
    session.change({"solver.rtol": 1e-2, "solver.atol": 1e-2})
    steps = session.sim.stats["steps"]
    session.sim.advance(0.2)
    assert session.sim.stats["steps"] - steps < tight and session.time == pytest.approx(t + 0.4)
