"""The session's selected body (Qt-free): which body the panels edit, the scene keys that
edit it, and refining one body's lattice."""
import numpy as np
import pytest

from softbody_app.core import load_preset
from softbody_app.gui.body_selection import body_keys, particles_per_edge
from softbody_app.gui.session import Session


def two_small_cubes():
    return load_preset("two-cubes").with_values({"bodies.0.n": 3, "bodies.1.n": 4})


def test_one_body_scenes_keep_their_old_keys():
    plane = load_preset("plane")
    assert body_keys(plane, 0, {"mass": 2.0, "springs.shear.stiffness": 10.0, "n": 5}) == {
        "body.mass": 2.0, "springs.shear.stiffness": 10.0, "body.n": 5}
    two = two_small_cubes()
    assert body_keys(two, 1, {"mass": 2.0, "springs.shear.stiffness": 10.0}) == {
        "bodies.1.mass": 2.0, "bodies.1.springs.shear.stiffness": 10.0}


def test_selected_body_edits_change_that_body_alone():
    session = Session(two_small_cubes())
    assert session.body_names() == ["0: lower (cube)", "1: upper (cube)"]
    with pytest.raises(ValueError, match="body: must be an integer in \\[0, 1\\]"):
        session.select_body(2)
    session.select_body(1)
    assert session.body_of_particle(26) == 0 and session.body_of_particle(27) == 1
    session.step_frame()
    t, x = session.time, session.state.x.copy()
    message = session.change_body({"springs.structural.damping": 7.0, "mass": 0.25})
    model = session.model
    upper = model.body == 1
    springs_upper = model.body[model.spring_ends[:, 0]] == 1
    structural = model.spring_type == 0
    assert np.all(model.spring_damping[springs_upper & structural] == 7.0)
    assert np.all(model.spring_damping[~springs_upper] == 60.0)
    assert np.all(model.spring_damping[springs_upper & ~structural] == 60.0)
    assert np.all(model.mass[upper] == 0.25) and np.all(model.mass[~upper] == 1.0)
    # live: the run goes on from the same state
    assert "applied live" in message and session.time == t
    np.testing.assert_array_equal(session.state.x, x)
    assert session.scene.bodies[1].mass == 0.25 and session.scene.bodies[0].mass == 1.0


def test_refining_the_ball_keeps_the_same_jelly():
    session = Session(load_preset("jelly-ball"))
    info = session.body_info
    n = particles_per_edge(session.body_spec, info)
    assert n >= 5
    mass = session.model.mass.sum()
    assert n % 2 == 1                                   # 2k + 1 points across a ball
    session.refine_body(n + 4)
    assert particles_per_edge(session.body_spec, session.body_info) == n + 4
    assert session.model.num_particles > info.stop - info.start
    # the same jelly: density x the ball's volume, whatever the lattice
    assert session.model.mass.sum() == pytest.approx(mass, rel=1e-9)
    # an even count steps away from the present one, both ways (the box's arrows)
    session.refine_body(n + 5)
    assert particles_per_edge(session.body_spec, session.body_info) == n + 6
    session.refine_body(n + 5)
    assert particles_per_edge(session.body_spec, session.body_info) == n + 4


def test_refining_the_mesh_body_steps_its_lattice_and_keeps_the_jelly():
    import softbody_app.meshes  # noqa: F401  the mesh reader

    session = Session(load_preset("gummy-star"))
    n = particles_per_edge(session.body_spec, session.body_info)
    mass, particles = session.model.mass.sum(), session.model.num_particles
    counts = []
    for wanted in (n + 2, n - 3):
        session.refine_body(wanted)
        counts.append(session.model.num_particles)
        assert particles_per_edge(session.body_spec, session.body_info) == wanted
        assert session.model.mass.sum() == pytest.approx(mass, rel=1e-9)
    # a finer lattice holds more particles, a coarser fewer, about as (n - 1)^3
    assert counts[0] > particles > counts[1]
    assert counts[0] / particles == pytest.approx(((n + 1) / (n - 1)) ** 3, rel=0.15)
