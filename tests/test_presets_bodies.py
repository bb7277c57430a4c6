"""The presets of several bodies and other shapes (issue 22): two-cubes, jelly-ball and
gummy-star (a mesh body) load as described, run
a short explicit and implicit simulation without divergence (no particle in a collider or in
the other body beyond the contact tolerance, no energy from nowhere), and draw as their
stored reference images.

The reference images were made from this branch's code with (repository root):

    softbody render --preset two-cubes --size 160x120 --at 0 --no-text \
        --screenshot tests/reference_images/two-cubes_160x120_t0.png
    softbody render --preset jelly-ball --size 160x120 --at 0 --no-text \
        --screenshot tests/reference_images/jelly-ball_160x120_t0.png
    softbody render --preset gummy-star --size 160x120 --at 0 --no-text \
        --screenshot tests/reference_images/gummy-star_160x120_t0.png
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import softbody_app.meshes  # noqa: F401  the mesh-body reader (gummy-star)
from core_helpers import run_recording
from softbody_app.core import Simulation, load_preset, preset_names

G = 9.8
REFERENCES = Path(__file__).parent / "reference_images"
NEW_PRESETS = ("two-cubes", "jelly-ball", "gummy-star")


def test_new_presets_are_listed_and_hold_their_bodies():
    assert set(NEW_PRESETS) <= set(preset_names())
    two = load_preset("two-cubes")
    assert [b.shape for b in two.bodies] == ["cube", "cube"]
    lower, upper = two.bodies
    assert [c.type for c in two.colliders] == ["plane"]
    # the lower cube starts 5 mm above the plane (y = -1), the upper one well above it
    assert lower.center[1] - lower.size / 2 == pytest.approx(-1.0 + 0.005)
    assert upper.center[1] - np.sqrt(3) * upper.size / 2 > lower.center[1] + lower.size / 2 + 1.0
    ball = load_preset("jelly-ball")
    (spec,) = ball.bodies
    assert spec.shape == "sphere" and [c.type for c in ball.colliders] == ["bowl"]
    assert spec.density > 0 and spec.youngs_modulus > 0 and spec.damping_ratio > 0
    sim = Simulation.from_scene(ball)
    bowl = sim.model.colliders[0]
    # the whole ball starts inside the bowl, below its rim, and weighs density x volume
    x = sim.state.x
    assert np.linalg.norm(x - np.asarray(bowl.center), axis=1).max() < bowl.radius
    assert x[:, 1].max() < bowl.center[1]
    info = sim.model.bodies[0]
    assert sim.model.mass.sum() == pytest.approx(spec.density * info.volume, rel=1e-6)
    assert info.volume == pytest.approx(4 / 3 * np.pi * spec.radius ** 3, rel=0.15)
    star = load_preset("gummy-star")
    (spec,) = star.bodies
    assert spec.shape == "mesh" and Path(spec.file).is_file() and spec.uses_material
    model = Simulation.from_scene(star).model
    info = model.bodies[0]
    # drawn by the mesh itself, carried by the lattice; all of it above the plane
    assert info.embedding is not None and len(info.embedding.faces) > 1000
    assert 500 < model.num_particles < 1500
    assert model.rest_positions[:, 1].min() > 1.0


#: (integrator, dt s, duration s): explicit Euler at the reference 1 ms, implicit Euler at a
#: display-rate step, dopri5 with 4 ms as its largest step; all long enough for the upper cube
#: to land (at about 0.6 s) and bounce
RUNS = (("explicit-euler", 0.001, 1.2), ("implicit-euler", 1 / 60, 1.5), ("dopri5", 0.004, 1.2))
#: body-on-body contact comes with issue 22's contact work (core/body_contact.py)
HAS_BODY_CONTACT = importlib.util.find_spec("softbody_app.core.body_contact") is not None


def small_two_cubes():
    return load_preset("two-cubes").with_values({"bodies.0.n": 6, "bodies.1.n": 6})


def check_run(sim, start, deepest, highest, integrator, dt, duration):
    """Finite, never deeper in a collider than the tolerance, no energy from nowhere."""
    assert np.isfinite(sim.state.x).all() and np.isfinite(sim.state.v).all()
    assert sim.time == pytest.approx(duration)
    assert deepest <= sim.model.contact.tolerance + 1e-12
    # dampers, restitution and friction only remove energy (explicit Euler: its own bias,
    # at most M g^2 t dt / 2, its free-fall lag)
    allowance = sim.model.mass.sum() * G ** 2 * duration * dt / 2 if integrator == "explicit-euler" else 0.0
    assert highest - start <= allowance + 1e-6 * abs(start)


@pytest.mark.parametrize("integrator, dt, duration", RUNS)
def test_two_cubes_run_without_divergence(integrator, dt, duration):
    sim, start, deepest, highest = run_recording(small_two_cubes(), integrator, dt, duration,
                                                 sample_every=10 if dt < 0.01 else 1)
    check_run(sim, start, deepest, highest, integrator, dt, duration)
    lower = sim.state.x[sim.model.body == 0]
    # the lower cube stays on the plane where it was put (the tilted impact, with body
    # contact, shoves it about 0.2 m along the plane against friction 0.3)
    assert lower[:, 1].min() >= -1.0 - sim.model.contact.tolerance
    assert np.abs(lower.mean(axis=0)[[0, 2]]).max() < 0.5
    energies = sim.energies()
    assert [b["name"] for b in energies["bodies"]] == ["lower", "upper"]
    for key in ("kinetic", "spring", "gravity", "total"):
        assert sum(b[key] for b in energies["bodies"]) == pytest.approx(energies[key], rel=1e-9, abs=1e-6)


@pytest.mark.skipif(not HAS_BODY_CONTACT, reason="body-on-body contact is not in this core yet "
                                                 "(issue 22's contact work, core/body_contact.py)")
@pytest.mark.parametrize("integrator, dt, duration", RUNS)
def test_two_cubes_upper_lands_on_the_lower_without_passing_through(integrator, dt, duration):
    scene = small_two_cubes()
    sim = Simulation.from_scene(scene)
    sim.set_integrator(integrator)
    sim.dt = dt
    tolerance = sim.model.contact.tolerance
    lowest_gap = np.inf
    for _ in range(int(round(duration / dt))):
        sim.step(1)
        x = sim.state.x
        lower, upper = x[sim.model.body == 0], x[sim.model.body == 1]
        # the lower cube stands unrotated: its top layer spans a square in x, z; an upper
        # particle over that square must be above the top layer's lowest particle
        layer = np.asarray(sim.model.bodies[0].lattice)[:, 1]
        top = lower[layer == layer.max()]
        over = ((upper[:, 0] > top[:, 0].min()) & (upper[:, 0] < top[:, 0].max())
                & (upper[:, 2] > top[:, 2].min()) & (upper[:, 2] < top[:, 2].max()))
        if over.any():
            lowest_gap = min(lowest_gap, float(upper[over, 1].min() - top[:, 1].min()))
    assert lowest_gap >= -tolerance            # never through the lower cube's top
    assert lowest_gap < 0.1                    # ... and it did land on it
    assert upper.mean(axis=0)[1] > lower.mean(axis=0)[1] + 0.5 * scene.bodies[0].size


@pytest.mark.parametrize("integrator, dt, duration", RUNS)
def test_jelly_ball_lands_in_the_bowl(integrator, dt, duration):
    scene = load_preset("jelly-ball")
    sim = Simulation.from_scene(scene)
    bowl = sim.model.colliders[0]
    centre = np.asarray(bowl.center)

    def wall_gap(x):  # m from the bowl's inner wall to the nearest particle
        return float((bowl.radius - np.linalg.norm(x - centre, axis=1)).min())

    gaps = [wall_gap(sim.state.x)]
    sim, start, deepest, highest = run_recording(scene, integrator, dt, duration,
                                                 sample_every=10 if dt < 0.01 else 1, watch=gaps.append,
                                                 measure=wall_gap)
    check_run(sim, start, deepest, highest, integrator, dt, duration)
    x = sim.state.x
    assert wall_gap(x) >= -sim.model.contact.tolerance             # inside the bowl
    # it started 1.8 m off the wall, fell onto it (and bounced): it touched within half a spacing
    assert gaps[0] > 0.5 and min(gaps) < 0.5 * sim.model.bodies[0].spacing.max()
    assert x.mean(axis=0)[1] < scene.bodies[0].center[1]


#: explicit Euler below the star's limit (0.58 ms: its 0.2 m lattice of the reference jelly)
STAR_RUNS = (("explicit-euler", 0.0004, 1.2), ("implicit-euler", 1 / 60, 1.5))


@pytest.mark.parametrize("integrator, dt, duration", STAR_RUNS)
def test_gummy_star_lands_on_the_plane(integrator, dt, duration):
    scene = load_preset("gummy-star")
    gaps = []
    sim, start, deepest, highest = run_recording(scene, integrator, dt, duration,
                                                 sample_every=25 if dt < 0.01 else 1, watch=gaps.append,
                                                 measure=lambda x: float(x[:, 1].min() + 1.0))
    check_run(sim, start, deepest, highest, integrator, dt, duration)
    # it fell about 2.4 m, reached the plane (y = -1) and is on it or bouncing just above
    assert min(gaps) < 0.5 * sim.model.bodies[0].spacing.max()
    assert sim.state.x.mean(axis=0)[1] < scene.bodies[0].center[1] - 2.0
    # the drawn mesh follows the lattice: every vertex within a cell of the particles
    drawn = sim.model.bodies[0].embedding.positions(sim.state.x)
    assert np.isfinite(drawn).all() and drawn[:, 1].min() > -1.0 - 2 * sim.model.bodies[0].spacing.max()


@pytest.mark.parametrize("preset", NEW_PRESETS)
def test_preset_render_matches_its_reference_image(preset, tmp_path, close_plotters):
    pv = pytest.importorskip("pyvista")
    from softbody_app.cli.main import main

    still = tmp_path / f"{preset}.png"
    args = ["render", "--preset", preset, "--size", "160x120", "--no-text", "--no-progress"]
    assert main(args + ["--at", "0", "--screenshot", str(still)]) == 0
    reference = REFERENCES / f"{preset}_160x120_t0.png"
    assert pv.compare_images(str(reference), str(still)) < 20
    # the comparison notices a change: the same scene 0.4 s later (the bodies have moved)
    later = tmp_path / f"{preset}-later.png"
    assert main(args + ["--at", "0.4", "--screenshot", str(later)]) == 0
    assert pv.compare_images(str(reference), str(later)) > 40


def test_two_cubes_preset_comes_to_rest_stacked():
    """The preset as shipped (n = 10, explicit Euler, 1 ms): after 6 s the upper cube sits on
    the lower one, centred, nearly still (its fall released about 5.9e4 J)."""
    sim = Simulation.from_scene(load_preset("two-cubes"))
    sim.advance(6.0)
    x, body = sim.state.x, sim.model.body
    lower, upper = x[body == 0].mean(axis=0), x[body == 1].mean(axis=0)
    assert upper[1] - lower[1] == pytest.approx(4.0, abs=0.1)     # one edge above, a little squashed
    assert np.hypot(upper[0] - lower[0], upper[2] - lower[2]) < 0.2
    assert sim.energies()["kinetic"] < 10.0
