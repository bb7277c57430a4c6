"""Contact, identical for every explicit integrator: no penetration, restitution, Coulomb friction,
quiet resting contact, no energy injected, no tunnelling at 50 m/s; collider geometry."""
from __future__ import annotations

import math

import numpy as np
import pytest

from core_helpers import (INTEGRATORS, PLANE_HEIGHT, center_of_mass, cube_scene, resting_cube_scene)
from softbody_app.core import Bowl, Plane, Simulation, Sphere, load_preset
from softbody_app.core.contact import constrain_accelerations, resolve_contacts
from softbody_app.core.model import ContactParameters

G = 9.8
TOL = 0.01  # m, the reference contact tolerance


def simulation(scene, name, dt):
    sim = Simulation.from_scene(scene)
    sim.set_integrator(name)
    sim.dt = dt
    return sim


def explicit_params(xfail=None):
    """INTEGRATORS as pytest params; ``xfail`` maps integrator name -> reason (strict)."""
    xfail = xfail or {}
    return [pytest.param(name, dt, id=name,
                         marks=[pytest.mark.xfail(strict=True, reason=xfail[name])] if name in xfail else [])
            for name, dt in INTEGRATORS]


# --- the response of one particle, by hand -----------------------------------------------
class _Contacts:
    """What the contact functions read from a model: colliders, contact parameters and, for
    the work of the move back onto a surface, masses (1 kg each), gravity and springs (none)."""

    def __init__(self, colliders, **contact):
        self.colliders = colliders
        self.contact = ContactParameters(**contact)
        self.mass = np.ones(64)
        self.gravity = np.array([0.0, -9.81, 0.0])
        self.spring_ends = np.zeros((0, 2), dtype=np.int64)
        self.rest_length = np.zeros(0)
        self.spring_stiffness = np.zeros(0)


FLOOR = _Contacts((Plane(point=(0.0, 0.0, 0.0), normal=(0.0, 1.0, 0.0)),), restitution=0.8, friction=0.3)


def respond(model, x0, v0, x, v, dt=0.001):
    """One particle's end-of-step impact response."""
    x0, v0, x, v = (np.array([a], dtype=float) for a in (x0, v0, x, v))
    resolve_contacts(model, x0, v0, x, v, dt)
    return x[0], v[0]


def stage(model, x, v, a, dt=0.001):
    """One particle's stage acceleration with its contact force."""
    x, v, a = (np.array([q], dtype=float) for q in (x, v, a))
    constrain_accelerations(model, x, v, a, x, dt)
    return a[0]


def test_fast_approach_is_reflected_with_restitution_and_coulomb_friction():
    # starts the step 1 cm above the floor falling at 2 m/s, ends 1 cm inside falling at 2.01 m/s
    x, v = respond(FLOOR, [0.0, 0.01, 0.0], [3.0, -2.0, 0.0], [0.003, -0.01, 0.0], [3.0, -2.01, 0.0])
    assert v[1] == pytest.approx(0.8 * 2.0)                  # -e (v0 . n): the approach at the step start
    impulse = 0.8 * 2.0 + 2.01                               # normal impulse per unit mass, m/s
    assert v[0] == pytest.approx(3.0 - 0.3 * impulse)        # sliding: tangential loses mu * impulse
    assert x[1] == pytest.approx(0.0, abs=1e-15)             # put back on the surface, not above it
    assert x[0] == pytest.approx(0.003 - 0.001 * 0.3 * impulse)  # tangentially: dt times the velocity change


def test_one_step_of_gravity_never_bounces():
    # at rest on the floor at the step start; the step's gravity takes it g dt = 9.8 m/s * dt into it
    # at dt = 0.1 s (0.98 m/s, faster than the 0.5 m/s threshold): the approach is v0 . n = 0
    x, v = respond(FLOOR, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, -0.098, 0.0], [0.0, -0.98, 0.0], dt=0.1)
    assert v[1] == 0.0 and x[1] == pytest.approx(0.0, abs=1e-15)


def test_slow_approach_is_inelastic_and_sticks_without_creep():
    # approach 0.1 m/s is below the 0.5 m/s restitution threshold: resting contact
    x, v = respond(FLOOR, [1.0, 0.0001, 2.0], [0.02, -0.1, 0.0], [1.0 + 2e-5, -1e-4, 2.0], [0.02, -0.1, 0.0])
    assert v[1] == pytest.approx(0.0, abs=1e-15)
    # mu * impulse = 0.03 m/s > 0.02 m/s tangential: the particle sticks ...
    assert np.allclose(v, 0.0, atol=1e-15)
    # ... and does not creep: tangentially it stays where it started the step (the uncorrected
    # step moved it 2e-5 m); normally it is on the surface
    assert np.allclose(x, [1.0, 0.0, 2.0], atol=1e-15)


def test_no_contact_band_above_the_surface():
    # ends the step 5 mm above the floor, approaching: not in contact (the old 1 cm band caught it)
    x, v = respond(FLOOR, [0.0, 0.01, 0.0], [1.0, -5.0, 0.0], [0.001, 0.005, 0.0], [1.0, -5.0, 0.0])
    assert np.allclose(v, [1.0, -5.0, 0.0]) and np.allclose(x, [0.001, 0.005, 0.0])
    a = stage(FLOOR, [0.0, 0.005, 0.0], [1.0, -5.0, 0.0], [0.0, -9.8, 0.0])
    assert np.array_equal(a, [0.0, -9.8, 0.0])


def test_penetrating_particle_moving_out_gets_no_friction():
    # inside by 2 mm but already separating at 0.5 m/s: no normal impulse, so no friction impulse
    x, v = respond(FLOOR, [0.0, -0.0025, 0.0], [1.0, 0.5, 0.0], [0.001, -0.002, 0.0], [1.0, 0.5, 0.0])
    assert x[1] == pytest.approx(0.0, abs=1e-15)
    assert v[0] == pytest.approx(1.0)
    # lifted 2 mm, it climbed that far against gravity: its outward speed pays m g h
    assert v[1] == pytest.approx(np.sqrt(0.5 ** 2 - 2 * 9.81 * 0.002))


def test_resting_particle_has_its_inward_acceleration_removed_and_sticks_inside_the_cone():
    # on the floor, at rest, pushed into it at 9.8 m/s^2 and sideways at 2 m/s^2 < mu g = 2.94
    a = stage(FLOOR, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [2.0, -9.8, 1.0])
    assert np.allclose(a, 0.0, atol=1e-15)
    # sideways at 4 m/s^2 > mu g: it slips, held back by mu g
    a = stage(FLOOR, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [4.0, -9.8, 0.0])
    assert np.allclose(a, [4.0 - 0.3 * 9.8, 0.0, 0.0])
    # pulled away from the floor: no contact force
    a = stage(FLOOR, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [4.0, 3.0, 0.0])
    assert np.array_equal(a, [4.0, 3.0, 0.0])


def test_sliding_particle_brakes_at_mu_times_its_normal_force():
    # sliding at 3 m/s along x, pressed with 20 m/s^2: friction mu * 20 = 6 m/s^2 against the slide
    a = stage(FLOOR, [0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, -20.0, 0.0])
    assert np.allclose(a, [-6.0, 0.0, 0.0])
    # sliding slower than the friction can stop within the step (6 m/s^2 * 1 ms > 1 mm/s): stops
    a = stage(FLOOR, [0.0, 0.0, 0.0], [0.001, 0.0, 0.0], [0.0, -20.0, 0.0])
    assert np.allclose(a, [-1.0, 0.0, 0.0])
    # leaving the floor at 1 m/s: free, whatever presses it
    a = stage(FLOOR, [0.0, 0.0, 0.0], [3.0, 1.0, 0.0], [0.0, -20.0, 0.0])
    assert np.array_equal(a, [0.0, -20.0, 0.0])


# --- collider geometry -------------------------------------------------------------------
def test_collider_signed_distances_normals_and_closest_points():
    tilted = Plane(point=(0.0, 0.0, 0.0), normal=(1.0, 1.0, 0.0))
    assert np.allclose(tilted.normal, np.array([1.0, 1.0, 0.0]) / math.sqrt(2))  # normalised
    p = np.array([[3.0, 1.0, 5.0]])
    assert tilted.signed_distance(p)[0] == pytest.approx(4.0 / math.sqrt(2))
    assert tilted.signed_distance(tilted.closest_point(p))[0] == pytest.approx(0.0, abs=1e-12)

    ball = Sphere(center=(0.0, -1.0, 0.0), radius=3.0)
    q = np.array([[0.0, 4.0, 0.0], [3.0, 3.0, 0.0], [0.0, -1.0, 0.0]])
    assert np.allclose(ball.signed_distance(q), [2.0, 5.0 - 3.0, -3.0])
    assert np.allclose(ball.normals(q[:2]), [[0, 1, 0], [0.6, 0.8, 0]])
    assert np.allclose(ball.closest_point(q[:1]), [[0.0, 2.0, 0.0]])
    assert np.all(np.isfinite(ball.normals(q[2:])))             # the centre itself: no NaN

    bowl = Bowl(center=(2.0, 7.0, 1.0), radius=7.0)
    inside = np.array([[2.0, 1.0, 1.0], [2.0, 0.0, 1.0], [2.0, -0.2, 1.0], [2.0, 9.0, 1.0],
                       [2.0, -5.0, 1.0]])
    phi = bowl.signed_distance(inside)
    assert phi[0] == pytest.approx(1.0)                        # 1 m above the bottom (y = 0)
    assert phi[1] == pytest.approx(0.0)
    assert phi[2] == pytest.approx(-0.2)                       # through the shell
    assert phi[3] == np.inf                                    # open on top: no contact above the rim
    assert phi[4] == np.inf                                    # far outside the shell: not dragged in
    assert np.allclose(bowl.normals(inside[:1]), [[0.0, 1.0, 0.0]])  # points back into the bowl
    # ... unless it started the step inside: then it is caught however far it went (no tunnelling)
    assert bowl.signed_distance(inside[4:], np.array([[2.0, 1.0, 1.0]]))[0] == pytest.approx(-5.0)
    assert np.allclose(bowl.closest_point(inside[:3]), [[2.0, 0.0, 1.0]] * 3)  # the bottom of the shell
    assert np.allclose(ball.normals(q[2:]), [[0.0, 1.0, 0.0]])  # the centre itself: pushed up


def test_the_compiled_contact_sees_the_colliders_own_distances():
    """One geometry source: a particle the numpy distance puts inside is resolved onto the
    surface the numpy closest point gives, for every kind."""
    rng = np.random.default_rng(3)
    for collider in (Plane(point=(0.0, -1.0, 0.0), normal=(1.0, 2.0, 0.5)),
                     Sphere(center=(0.0, -1.0, 0.0), radius=3.0), Bowl(center=(2.0, 7.0, 1.0), radius=7.0)):
        model = _Contacts((collider,), restitution=0.0, friction=0.0)
        x = collider.closest_point(rng.normal(0.0, 4.0, (32, 3)) + [0.0, -1.0, 0.0])
        x -= 1e-3 * collider.normals(x)                          # 1 mm inside
        x = x[np.isfinite(collider.signed_distance(x))]
        assert np.allclose(collider.signed_distance(x), -1e-3)
        expected = collider.closest_point(x)
        moved = x.copy()
        resolve_contacts(model, x, np.zeros_like(x), moved, np.zeros_like(x), 1e-3)
        assert np.allclose(moved, expected, atol=1e-12), type(collider).__name__


# --- restitution -------------------------------------------------------------------------
@pytest.mark.parametrize("name, dt", explicit_params())
def test_free_particles_rebound_with_restitution(name, dt):
    """Springs all off: 27 free particles, dropped flat from 1, 3 and 5 m, each rebounds at 0.8 v."""
    if name == "implicit-euler":
        dt = 1e-3  # backward Euler's own free-fall error at 1/60 s (g dt per step) exceeds the 2 % asked here
    off = {f"springs.{t}.{c}": 0.0 for t in ("structural", "shear", "bending") for c in ("stiffness", "damping")}
    # nothing acts between them: no springs, and no self-contact of the lattice's surface
    scene = cube_scene(3, **{"body.center": [0.0, PLANE_HEIGHT + 3.0, 0.0],
                             "body_contact.self_contact": False, **off})
    sim = simulation(scene, name, dt)
    assert sim.model.num_springs == 0
    drop = sim.state.x[:, 1] - PLANE_HEIGHT                    # 1, 3 or 5 m
    impact = np.full(27, np.nan)
    rebound = np.full(27, np.nan)
    apex = np.full(27, -np.inf)
    while sim.time < 1.6:
        v_before = sim.state.v[:, 1].copy()
        sim.step(1)
        assert sim.max_penetration() <= TOL
        v_after = sim.state.v[:, 1]
        bounced = (v_before < 0) & (v_after > 0) & np.isnan(impact)
        impact[bounced] = -v_before[bounced]
        rebound[bounced] = v_after[bounced]
        rising = ~np.isnan(impact)
        apex[rising] = np.maximum(apex[rising], sim.state.x[rising, 1] - PLANE_HEIGHT)
    low = drop < 4.0                                           # the 1 m and 3 m layers are back up
    assert np.all(~np.isnan(impact))
    assert np.allclose(impact, np.sqrt(2 * G * drop), rtol=0.02)  # fell freely
    assert np.allclose(rebound / impact, 0.8, rtol=0.02)
    assert np.allclose(apex[low], 0.8 ** 2 * drop[low], rtol=0.05)  # rebound height e^2 h


# --- Coulomb friction --------------------------------------------------------------------
def tilted_gravity_scene(friction):
    """A 4^3 cube resting on the plane with gravity tilted 30 degrees towards +x."""
    s, c = math.sin(math.radians(30)), math.cos(math.radians(30))
    return resting_cube_scene(4, **{"world.gravity": [G * s, -G * c, 0.0], "contact.friction": friction})


@pytest.mark.parametrize("name, dt", explicit_params())
def test_cube_slides_like_a_block_with_coulomb_friction(name, dt):
    sim = simulation(tilted_gravity_scene(0.3), name, dt)
    sim.advance(0.5)                                           # land and settle
    times, speeds, heights = [], [], []
    for _ in range(50):
        sim.advance(0.02)
        times.append(sim.time)
        speeds.append(center_of_mass(sim.model, sim.state.v)[0])
        heights.append(center_of_mass(sim.model, sim.state.x)[1])
    acceleration = np.polyfit(times, speeds, 1)[0]
    expected = G * (math.sin(math.radians(30)) - 0.3 * math.cos(math.radians(30)))  # 2.354 m/s^2
    assert expected == pytest.approx(2.354, abs=1e-3)
    assert acceleration == pytest.approx(expected, rel=0.02)
    assert np.ptp(heights) < 0.01                              # slides, does not hop or tip
    assert sim.max_penetration() <= TOL


@pytest.mark.parametrize("name, dt", explicit_params())
def test_cube_sticks_when_friction_exceeds_the_slope(name, dt):
    sim = simulation(tilted_gravity_scene(1.5), name, dt)      # mu = 1.5 > tan 30 = 0.577
    sim.advance(0.5)
    layer = np.flatnonzero(sim.state.x[:, 1] < PLANE_HEIGHT + 2 * TOL)
    assert len(layer) == 16                                    # the whole bottom face touches
    start = sim.state.x[layer].copy()
    sim.advance(2.0)
    assert np.linalg.norm(sim.state.x[layer] - start, axis=1).max() < 0.01


# --- resting contact ---------------------------------------------------------------------
@pytest.mark.parametrize("name, dt", explicit_params())
def test_dropped_cube_comes_to_rest_quietly(name, dt):
    sim = simulation(resting_cube_scene(4, gap=0.5), name, dt)
    sim.advance(2.0)
    start = sim.state.x.copy()
    speeds, energies = [], []
    for _ in range(50):                                        # watch 0.5 s, every 10 ms
        sim.advance(0.01)
        speeds.append(np.linalg.norm(sim.state.v, axis=1).max())
        energies.append(sim.energies()["kinetic"])
        # always supported by the plane: no penetration, bottom layer in contact
        phi = sim.state.x[:, 1] - PLANE_HEIGHT
        assert phi.min() >= -TOL
        assert np.sort(phi)[15] <= 2 * TOL                     # all 16 bottom particles touch
    assert np.linalg.norm(sim.state.x - start, axis=1).max() < 1e-4  # positions still
    assert max(speeds) < 0.01                                  # m/s: no chatter
    assert max(energies) < 1e-3                                # J (the drop released ~310 J)
    height = center_of_mass(sim.model, sim.state.x)[1] - PLANE_HEIGHT
    assert height == pytest.approx(2.0, abs=0.05)              # on its face, barely squashed


# --- contact must not inject energy ------------------------------------------------------
@pytest.mark.parametrize("name, dt", [(n, d) for n, d in INTEGRATORS if n != "explicit-euler"])
def test_total_energy_never_rises_through_landing(name, dt):
    """With dampers, restitution <= 1 and friction, the total energy can only fall, step by step.

    Midpoint and RK4 alone conserve it to ~1e-9 J per step here; explicit Euler is left out
    because it gains energy by itself (its free-fall bias m g^2 dt^2 / 2 per step and more).
    """
    sim = simulation(cube_scene(4, **{"body.center": [0.0, 3.0, 0.0], "body.rotation": 30.0}), name, dt)
    previous = start = sim.energies()["total"]
    worst = 0.0
    for _ in range(int(round(1.5 / dt))):
        sim.step(1)
        total = sim.energies()["total"]
        worst = max(worst, total - previous)
        previous = total
    assert worst < 1e-6 * abs(start)                           # J (start ~ 1.9 kJ)


# --- hard case: a 50 m/s impact ----------------------------------------------------------
def test_fifty_metres_per_second_impact_does_not_tunnel_rk4():
    scene = load_preset("plane").with_values({"body.center": [0.0, 3.0, 0.0], "body.velocity": [0.0, -50.0, 0.0]})
    sim = simulation(scene, "rk4", 0.001)                      # 5 cm per step: 5x the tolerance
    start = sim.energies()["total"]
    deepest = 0.0
    for _ in range(1000):
        sim.step(1)
        deepest = max(deepest, sim.max_penetration())
    assert deepest <= TOL
    x = sim.state.x
    assert np.all(np.isfinite(x))
    assert np.all(x[:, 1] >= PLANE_HEIGHT - TOL)               # every particle still above the plane
    assert sim.energies()["total"] < start
    assert np.abs(center_of_mass(sim.model, sim.state.v)[1]) < 50.0 * 0.2   # the impact was stopped


# --- hard case: a fast particle against the bowl's wall at a large step ----------------
def test_fast_particles_do_not_tunnel_through_the_bowl_at_a_large_step():
    """Springs off, so explicit Euler is exact-enough ballistics at any dt: only contact is tested."""
    off = {f"springs.{t}.{c}": 0.0 for t in ("structural", "shear", "bending") for c in ("stiffness", "damping")}
    scene = cube_scene(2, **{"body.size": 0.5, "body.center": [2.0, 3.0, 1.0], "body.velocity": [0.0, -40.0, 0.0],
                             "colliders": [{"type": "bowl"}], **off})
    dt = 1.0 / 60.0                                            # 0.67 m per step at 40 m/s
    sim = simulation(scene, "explicit-euler", dt)
    bowl = sim.model.colliders[0]
    for _ in range(30):
        sim.step(1)
        x = sim.state.x
        below_rim = x[:, 1] < bowl.center[1]
        r = np.linalg.norm(x - np.asarray(bowl.center), axis=1)
        assert np.all(r[below_rim] <= bowl.radius + TOL)       # never outside the wall below the rim


def test_explicit_impacts_follow_the_shared_restitution_rule():
    """The compiled impact loop applies the one contact law (``contact_law``, implicit Euler's too)."""
    from softbody_app.core.contact_law import rebound_speeds
    approach = np.array([-3.0, -1.0, -0.6, -0.5, -0.49, -0.1, 0.0, 0.2])   # v0 . n, m/s
    vn_end = np.array([-3.1, -1.1, -0.7, -0.6, -0.59, -0.2, -0.1, 0.3])    # v . n at the step end
    k = len(approach)
    x0 = np.zeros((k, 3)) + [0.0, 0.001, 0.0]
    v0 = np.zeros((k, 3)); v0[:, 1] = approach
    x = np.zeros((k, 3)) - [0.0, 0.001, 0.0]                           # all end inside the floor
    v = np.zeros((k, 3)); v[:, 1] = vn_end
    resolve_contacts(FLOOR, x0, v0, x, v, 0.001)
    c = FLOOR.contact
    expected = np.maximum(np.maximum(vn_end, 0.0),
                          rebound_speeds(np.maximum(-approach, 0.0), c.restitution, c.restitution_threshold))
    assert np.array_equal(v[:, 1], expected)
    # e v from twice the threshold up; between, the smoothstep 3u^2 - 2u^3 of u = v / v_th - 1
    assert np.allclose(v[:2, 1], [2.4, 0.8])
    assert v[2, 1] == pytest.approx(0.8 * 0.6 * (3 * 0.2 ** 2 - 2 * 0.2 ** 3))
    assert np.all(v[3:7, 1] == 0.0) and v[7, 1] == pytest.approx(0.3)
