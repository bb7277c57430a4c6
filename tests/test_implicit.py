"""Implicit Euler: its derivatives, its equations, its stability and its contact."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from softbody_app.bench.perf import same_jelly_values
from softbody_app.core import Simulation, build_model, load_preset
from softbody_app.core.implicit_contacts import STICK
from softbody_app.core.errors import SimulationDiverged
from softbody_app.core.implicit_euler import ImplicitEuler
from softbody_app.core.implicit_terms import potential_and_gradient, spring_directions
from softbody_app.core.scene import Scene
from softbody_app.core.spring_forces import internal_forces

SPRING_KINDS = ("structural", "shear", "bending")


def _scene(**values):
    base = Scene().with_values({"colliders": [], "body.center": [0.0, 0.0, 0.0]})
    return base.with_values(values)


def _springs(k, d):
    out = {}
    for kind in SPRING_KINDS:
        out[f"springs.{kind}.stiffness"] = k
        out[f"springs.{kind}.damping"] = d
    return out


def _steps(sim, count):
    """The state before and after each of ``count`` steps."""
    for _ in range(count):
        old = sim.state
        yield old, sim.step()


def _step_impulse(model, old, new, h):
    """What backward Euler leaves unbalanced in the step old -> new, per particle: zero for a
    free particle of a converged step, the contact impulse J for a contacting one.  From the
    momentum balance of E, m (v1 - v0) - h (f_spring(x1) + f_damper + m g), with each damper
    along its spring's direction at the step start (as E freezes it) and v1 = (x1 - x0) / h,
    the solve's own velocity (restitution afterwards changes contacts' velocities, not positions)."""
    a, b = model.spring_ends[:, 0], model.spring_ends[:, 1]
    v1 = (new.x - old.x) / h
    springs = internal_forces(model, new.x, np.zeros_like(v1))
    u0 = old.x[a] - old.x[b]
    u0 /= np.linalg.norm(u0, axis=1)[:, None]
    closing = np.einsum("ij,ij->i", v1[a] - v1[b], u0)
    damper = -(model.spring_damping * closing)[:, None] * u0
    dampers = np.zeros_like(new.v)
    np.add.at(dampers, a, damper)
    np.add.at(dampers, b, -damper)
    m = model.mass[:, None]
    return m * (v1 - old.v) - h * (springs + dampers + m * model.gravity)


def _collider_normals(model, x):
    """Per particle the unit normal of its nearest collider at x (a preset may have two:
    the sphere's floor catches the cube after it rolls off)."""
    distances = np.array([c.signed_distance(x) for c in model.colliders])
    nearest = np.argmin(distances, axis=0)
    normals = np.array([c.normals(x) for c in model.colliders])
    return normals[nearest, np.arange(len(x))], distances.min(axis=0)


def _perturbed(model, scale, seed=0):
    rng = np.random.default_rng(seed)
    x = model.rest_positions + scale * rng.standard_normal(model.rest_positions.shape)
    v = rng.standard_normal(x.shape)
    return x, v


def _fd_jacobian(fun, z, eps=1e-6):
    """Central finite-difference Jacobian of fun: (N, 3) -> (N, 3), as a dense (3N, 3N) array."""
    base = z.copy()
    cols = []
    for k in range(base.size):
        plus, minus = base.copy(), base.copy()
        plus.flat[k] += eps
        minus.flat[k] -= eps
        cols.append(((fun(plus) - fun(minus)) / (2 * eps)).ravel())
    return np.array(cols).T


def test_hessian_is_minus_force_jacobians_by_finite_differences():
    """H = M + h^2 (-df/dx) + h (-df/dv) with the analytic spring and damper Jacobians.

    df/dx is the spring part (at rest velocities the damper force and its x-derivative
    vanish); the damper's direction is frozen at the step start, so H has no x-derivative
    of the damper, as in Baraff & Witkin.
    """
    model = build_model(_scene(**{"body.n": 3}, **_springs(2000.0, 60.0)))
    x, v = _perturbed(model, 0.08)
    h = 0.01
    solver = ImplicitEuler(model)
    spring_directions(x, model.spring_ends, solver._u0)  # damper direction frozen at x
    H = solver.hessian(x, h, clamp=False).toarray()
    dfdx = _fd_jacobian(lambda y: internal_forces(model, y, np.zeros_like(v)), x)
    dfdv = _fd_jacobian(lambda w: internal_forces(model, x, w), v)
    M = np.diag(np.repeat(model.mass, 3))
    expected = M - h * h * dfdx - h * dfdv
    assert np.abs(H - expected).max() < 1e-5 * np.abs(expected).max()
    assert np.abs(H - H.T).max() < 1e-12 * np.abs(H).max()


def test_gradient_of_incremental_potential_by_finite_differences():
    model = build_model(_scene(**{"body.n": 3}, **_springs(500.0, 30.0)))
    x0, v0 = _perturbed(model, 0.05, seed=1)
    x = x0 + 0.01 * np.random.default_rng(2).standard_normal(x0.shape)
    h = 1 / 60
    u0 = np.zeros((model.num_springs, 3))
    spring_directions(x0, model.spring_ends, u0)
    xhat = x0 + h * v0 + h * h * model.gravity
    args = (x0, xhat, model.mass, model.spring_ends, model.rest_length,
            model.spring_stiffness, model.spring_damping, u0, h)
    grad = np.zeros_like(x)
    potential_and_gradient(x, *args, grad)

    def energy(y):
        return potential_and_gradient(y, *args, np.zeros_like(y))

    fd = np.zeros(x.size)
    for k in range(x.size):
        p, m = x.copy(), x.copy()
        p.flat[k] += 1e-6
        m.flat[k] -= 1e-6
        fd[k] = (energy(p) - energy(m)) / 2e-6
    assert np.abs(fd - grad.ravel()).max() < 1e-6 * np.abs(grad).max()


def test_filtered_pcg_matches_scipy_sparse_direct_solve():
    """The solver's matrix-free PCG on the spring blocks solves the same filtered system
    S H S y = S b as SciPy's sparse LU on the assembled matrix (some particles sticking,
    some sliding on tilted planes)."""
    from softbody_app.core.pcg import FilteredPCG, hessian_product

    model = build_model(_scene(**{"body.n": 4}, **_springs(2000.0, 60.0)))
    x, _ = _perturbed(model, 0.05, seed=4)
    h = 1 / 60
    solver = ImplicitEuler(model)
    spring_directions(model.rest_positions, model.spring_ends, solver._u0)
    H = solver.hessian(x, h, clamp=True)
    rng = np.random.default_rng(5)
    p = rng.standard_normal(x.shape)
    product = np.zeros_like(p)
    hessian_product(model.spring_ends, solver._blocks, model.mass, p, product)
    assert np.abs(product.ravel() - H @ p.ravel()).max() < 1e-12 * np.abs(product).max()

    n = model.num_particles
    mode = np.zeros(n, dtype=np.int8)
    normal = np.zeros((n, 3))
    mode[:6] = 2                                  # sticking
    mode[6:16] = 1                                # sliding on planes of random tilt
    tilted = rng.standard_normal((10, 3)) + [0.0, 3.0, 0.0]
    normal[6:16] = tilted / np.linalg.norm(tilted, axis=1)[:, None]
    S = np.repeat(np.eye(3)[None], n, axis=0)
    S[mode == 2] = 0.0
    S[6:16] -= normal[6:16, :, None] * normal[6:16, None, :]
    S = sp.block_diag(list(S), format="csr")
    b = rng.standard_normal(x.shape)
    # (S H S + I - S) y = S b has the filtered system's solution, which lies in range(S)
    A = (S @ H @ S + sp.identity(3 * n) - S).tocsc()
    expected = spla.spsolve(A, S @ b.ravel()).reshape(-1, 3)
    y = np.zeros_like(b)
    iterations = FilteredPCG(model).solve(solver._blocks, solver._diagonal, b, y,
                                          mode, normal, 1e-12, 0.0, 1000)
    assert 0 < iterations < 1000
    assert np.abs(y - expected).max() < 1e-9 * np.abs(expected).max()
    assert np.abs(y[:6]).max() == 0.0
    assert np.abs(np.einsum("ij,ij->i", y[6:16], normal[6:16])).max() < 1e-12


@pytest.mark.parametrize("squeeze, h", [(0.6, 0.1), (0.9, 0.05)])
def test_cg_on_an_indefinite_hessian_reports_negative_curvature_or_solves_it(squeeze, h):
    """On a squeezed cube the exact Hessian is indefinite (at 60 %, even particles' own
    3x3 blocks are).

    CG must then either report the negative curvature it meets or return a true
    solution; a preconditioner built from indefinite blocks made it stop after an
    iteration or two and report success with a residual as large as the right-hand
    side.  Where it meets the negative curvature after some iterations (at 90 %), the
    iterate reached lowers the quadratic model 1/2 y.H y - b.y, which makes it the
    descent direction the solver then takes (truncated Newton).
    """
    from softbody_app.core.pcg import FilteredPCG

    model = build_model(_scene(**{"body.n": 4}, **_springs(2000.0, 60.0)))
    centre = model.rest_positions.mean(axis=0)
    x = centre + squeeze * (model.rest_positions - centre)
    solver = ImplicitEuler(model)
    spring_directions(x, model.spring_ends, solver._u0)
    H = solver.hessian(x, h, clamp=False).toarray()
    assert np.linalg.eigvalsh(H).min() < 0.0            # the case this test is about
    n = model.num_particles
    if squeeze == 0.6:
        blocks = np.array([H[3 * i:3 * i + 3, 3 * i:3 * i + 3] for i in range(n)])
        assert np.linalg.eigvalsh(blocks).min() < 0.0
    rng = np.random.default_rng(11)
    mode = np.zeros(n, dtype=np.int8)
    normal = np.zeros((n, 3))
    truncated = 0
    for trial in range(5):
        b = rng.standard_normal((n, 3))
        y = np.zeros_like(b)
        iterations = FilteredPCG(model).solve(solver._blocks, solver._diagonal, b, y,
                                              mode, normal, 1e-10, 0.0, 1000)
        if iterations >= 0:
            residual = np.linalg.norm(b.ravel() - H @ y.ravel())
            assert residual < 1e-8 * np.linalg.norm(b), (trial, iterations, residual)
        elif iterations < -1:
            truncated += 1
            assert 0.5 * y.ravel() @ H @ y.ravel() - b.ravel() @ y.ravel() < 0.0
    if squeeze == 0.9:
        assert truncated == 5


def test_clamped_hessian_stays_positive_definite_under_compression():
    """Squeezed to 70 %, the exact Hessian is indefinite at a large step; the clamped one is not."""
    model = build_model(_scene(**{"body.n": 3}, **_springs(2000.0, 0.0)))
    x = 0.7 * model.rest_positions
    solver = ImplicitEuler(model)
    h = 0.1
    exact = np.linalg.eigvalsh(solver.hessian(x, h, clamp=False).toarray())
    clamped = np.linalg.eigvalsh(solver.hessian(x, h, clamp=True).toarray())
    assert exact.min() < 0.0
    assert clamped.min() >= model.mass.min() * (1 - 1e-9)


def test_linearized_step_is_baraff_witkin():
    """One iteration solves (M - h df/dv - h^2 df/dx) dv = h (f0 + h df/dx v0)."""
    model = build_model(_scene(**{"body.n": 3}, **_springs(2000.0, 60.0)))
    x0, v0 = _perturbed(model, 0.03, seed=3)
    h = 1 / 60
    sim = Simulation(model, "implicit-euler", h, linearized=True, cg_tolerance=1e-12)
    sim.reset()
    sim.state.x[:] = x0
    sim.state.v[:] = v0
    new = sim.step()
    f0 = internal_forces(model, x0, v0) + model.mass[:, None] * model.gravity
    dfdx = _fd_jacobian(lambda y: internal_forces(model, y, np.zeros_like(v0)), x0)
    dfdv = _fd_jacobian(lambda w: internal_forces(model, x0, w), v0)
    M = np.diag(np.repeat(model.mass, 3))
    A = M - h * dfdv - h * h * dfdx
    b = h * (f0.ravel() + h * dfdx @ v0.ravel())
    dv = np.linalg.solve(A, b).reshape(-1, 3)
    assert np.abs(new.v - (v0 + dv)).max() < 1e-6 * np.abs(dv).max()
    assert np.abs(new.x - (x0 + h * (v0 + dv))).max() < 1e-8 + 1e-6 * h * np.abs(dv).max()


def test_converged_step_satisfies_backward_euler():
    """Without dampers: M (v1 - v0) = h (f(x1) + M g) with x1 = x0 + h v1, to the tolerance."""
    model = build_model(_scene(**{"body.n": 4}, **_springs(2000.0, 0.0)))
    x0, v0 = _perturbed(model, 0.05, seed=4)
    h = 1 / 30
    sim = Simulation(model, "implicit-euler", h, newton_tolerance=1e-9, cg_tolerance=1e-10)
    sim.state.x[:] = x0
    sim.state.v[:] = v0
    old = sim.state
    new = sim.step()
    residual = _step_impulse(model, old, new, h)
    assert np.allclose(new.x, x0 + h * new.v, atol=1e-12)
    impulse_scale = h * np.abs(internal_forces(model, new.x, new.v)).max()
    assert np.abs(residual).max() < 1e-6 * impulse_scale


def test_relaxed_body_in_free_fall_is_solved_exactly_without_newton_iterations():
    """A body at its rest shape moving rigidly under gravity: backward Euler's answer is
    v1 = v0 + h g, x1 = x0 + h v1 exactly (no spring is stretched), and the solver, starting
    at that prediction, must see that it is converged and spend no Newton iteration."""
    model = build_model(_scene(**{"body.n": 5}, **_springs(2000.0, 60.0)))
    h = 1 / 60
    sim = Simulation(model, "implicit-euler", h)
    v0 = np.array([1.0, 2.0, -0.5])
    sim.state.v[:] = v0
    for k in range(1, 6):
        x_prev = sim.state.x.copy()
        new = sim.step()
        assert np.abs(new.v - (v0 + k * h * model.gravity)).max() < 1e-12
        assert np.abs(new.x - (x_prev + h * new.v)).max() < 1e-12
    assert sim.stats["newton_iterations"] == 0


def test_every_step_meets_the_newton_tolerance():
    """Without dampers, the backward Euler residual M (v1 - v0) - h (f(x1) + M g) per mass stays
    below the Newton tolerance (m/s) at every step of a tumbling, wobbling body."""
    tolerance = 1e-4
    model = build_model(_scene(**{"body.n": 5}, **_springs(2000.0, 0.0)))
    x0, v0 = _perturbed(model, 0.05, seed=7)
    h = 1 / 60
    sim = Simulation(model, "implicit-euler", h, newton_tolerance=tolerance)
    sim.state.x[:] = x0
    sim.state.v[:] = v0
    worst = 0.0
    for _ in range(20):
        v_prev = sim.state.v.copy()
        new = sim.step()
        residual = (new.v - v_prev) - h * (internal_forces(model, new.x, new.v) / model.mass[:, None]
                                           + model.gravity)
        worst = max(worst, float(np.abs(residual).max()))
    assert sim.stats["newton_iterations"] >= 20   # every step had work to do
    assert worst < tolerance


@pytest.mark.parametrize("preset", ["tilted-plane", "bowl"])
def test_every_step_in_contact_meets_the_newton_tolerance(preset):
    """A cube landing and sliding with friction, its contact set revised many times a step:
    at the end of every step each particle off the colliders is balanced, its backward Euler
    residual (E's momentum balance, with the dampers along their start-of-step directions)
    below the Newton tolerance per mass.  The solver updates E and its gradient by the
    friction's change alone where a revision moves no particle; a stale or wrong gradient
    there would let Newton stop with these particles unbalanced."""
    tolerance = 1e-4
    sim = Simulation.from_scene(load_preset(preset).with_values({
        "body.n": 5, "contact.restitution": 0.0, "solver.integrator": "implicit-euler",
        "solver.dt": 1 / 60, "solver.newton_tolerance": tolerance}))
    model = sim.model
    h = sim.dt
    worst = 0.0
    checked = 0
    for old, new in _steps(sim, 120):
        _, distance = _collider_normals(model, new.x)
        free = distance > 1e-6
        residual = _step_impulse(model, old, new, h)[free] / model.mass[free, None]
        checked += int(free.sum())
        worst = max(worst, float(np.abs(residual).max(initial=0.0)))
    assert sim.stats["contact_rounds"] > 2 * 60    # the contact set was revised, round after round
    assert checked > 0
    assert worst < tolerance


def test_a_step_that_does_not_converge_is_taken_in_halved_substeps():
    """Capped at two Newton iterations, no 0.05 s step of the spinning cube meets the
    tolerance: none is kept, each is taken as halved substeps that do, and the run is a
    run of 0.025 s steps (capped alike) with each pair counted as one step of 0.05 s."""
    model = build_model(load_preset("free").with_values({"body.n": 4}))
    split = Simulation(model, "implicit-euler", 0.05, max_newton_iterations=2)
    split.step(5)
    halves = Simulation(model, "implicit-euler", 0.025, max_newton_iterations=2)
    halves.step(10)
    stats = split.stats
    assert split.steps == 5 and split.time == pytest.approx(0.25, abs=1e-15)
    assert stats["split_steps"] == 5 and stats["substeps"] >= 10
    assert stats["unconverged_steps"] >= 5      # the solves that were not kept
    # the same substeps as the halved run (which splits some of its own steps): ten substeps,
    # each within the tolerance (1e-4 m/s) of the same backward Euler step of 0.025 s
    assert np.abs(split.state.x - halves.state.x).max() < 10 * 1e-4 * 0.025


def test_a_step_that_cannot_converge_raises_with_what_was_tried():
    """One Newton iteration cannot meet 1e-9 m/s on a wobbling body at any substep: the
    step raises SimulationDiverged naming the tolerance and the smallest substep, and the
    simulation keeps its last good state."""
    model = build_model(_scene(**{"body.n": 4}, **_springs(2000.0, 60.0)))
    x0, v0 = _perturbed(model, 0.05, seed=8)
    sim = Simulation(model, "implicit-euler", 1 / 60, max_newton_iterations=1, newton_tolerance=1e-9)
    sim.state.x[:] = x0
    sim.state.v[:] = v0
    with pytest.raises(SimulationDiverged) as raised:
        sim.step()
    message = str(raised.value)
    assert "1e-09 m/s" in message and "halved down to 1.63e-05 s" in message
    assert sim.steps == 0 and sim.time == 0.0
    assert np.array_equal(sim.state.x, x0)


def test_implicit_euler_converges_with_order_one():
    scene = load_preset("free").with_values({"body.n": 3, "solver.duration": 0.5})
    model = build_model(scene)
    ref = Simulation(model, "rk4", 1e-4)
    ref.advance(0.5)
    errors = []
    dts = [0.01, 0.005, 0.0025, 0.00125]
    for dt in dts:
        sim = Simulation(model, "implicit-euler", dt, newton_tolerance=1e-10, cg_tolerance=1e-10)
        sim.advance(0.5)
        errors.append(np.sqrt(np.mean(np.sum((sim.state.x - ref.state.x) ** 2, axis=1))))
    order = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert 0.85 < order < 1.2, (order, errors)


def test_backward_euler_dissipates_energy_without_dampers():
    """No dampers, no contact, no gravity: the total energy falls every step (numerical damping)."""
    sim = Simulation.from_scene(load_preset("free").with_values({
        "body.n": 5, "solver.integrator": "implicit-euler", "solver.dt": 1 / 30}))
    energy = [sim.energies()["total"]]
    for _ in range(45):
        sim.step()
        energy.append(sim.energies()["total"])
    energy = np.array(energy)
    assert np.all(np.diff(energy) <= 1e-9 * energy[0])
    assert energy[-1] < 0.9 * energy[0]


def _run_checked(sim, duration):
    """Step to ``duration``; return the largest total energy and penetration seen."""
    top = sim.energies()["total"]
    deepest = 0.0
    while sim.time < duration - 1e-9:
        sim.step()
        top = max(top, sim.energies()["total"])
        deepest = max(deepest, sim.max_penetration())
        assert np.isfinite(sim.state.x).all()
    return top, deepest


@pytest.mark.parametrize("dt, stiffness", [(1 / 60, 2000.0), (1 / 30, 1e5), (0.05, 1e5)])
def test_large_steps_stay_finite_on_the_plane_and_never_gain_energy(dt, stiffness):
    scene = load_preset("plane").with_values({
        "solver.integrator": "implicit-euler", "solver.dt": dt, **{
            f"springs.{k}.stiffness": stiffness for k in SPRING_KINDS}})
    sim = Simulation.from_scene(scene)
    start = sim.energies()["total"]
    top, deepest = _run_checked(sim, 2.5)
    assert top <= start + 1e-9 * abs(start)
    assert deepest <= sim.model.contact.tolerance
    plane_y = -1.0
    assert sim.state.x[:, 1].min() > plane_y - sim.model.contact.tolerance
    # it has landed: the lowest particles sit on the plane
    assert sim.state.x[:, 1].min() < plane_y + 0.05


@pytest.mark.parametrize("damping", [60.0, 200.0])
def test_very_stiff_small_cube_lands_in_large_steps_without_gaining_energy(damping):
    """The bench's hardest case (n = 5, K = 2e5 N/m, dt = 0.05 s): no Newton iterate may
    leave a particle inside the plane for the end of the step to project out; that loads
    its stiff springs with nothing to balance them: 9e5 J gained in one step."""
    scene = load_preset("plane").with_values({
        "body.n": 5, "solver.integrator": "implicit-euler", "solver.dt": 0.05,
        **_springs(2e5, damping)})
    sim = Simulation.from_scene(scene)
    start = sim.energies()["total"]
    top, deepest = _run_checked(sim, 2.0)
    assert top <= start + 1e-9 * abs(start)
    assert deepest <= sim.model.contact.tolerance
    assert sim.state.x[:, 1].min() < -1.0 + 0.05  # it has landed


@pytest.mark.parametrize("terrain", ["plane", "sphere"])
def test_50_metre_per_second_impact_does_not_tunnel(terrain):
    scene = load_preset("plane").with_values({
        "body.n": 6, "body.center": [0.3, 4.5, 0.2], "body.velocity": [0.0, -50.0, 0.0],
        "colliders": [{"type": terrain}], "solver.integrator": "implicit-euler", "solver.dt": 1 / 60})
    sim = Simulation.from_scene(scene)
    collider = sim.model.colliders[0]
    for _ in range(30):
        sim.step()
        assert collider.signed_distance(sim.state.x).min() > -sim.model.contact.tolerance
    # the body was stopped on the near side: its centre is above the collider's top
    top = -1.0 if terrain == "plane" else 2.0
    assert sim.state.x[:, 1].mean() > top


def test_restitution_rebounds_free_particles_with_e():
    """Springs off: each particle is a ball dropped on the plane, bouncing back at e v."""
    scene = load_preset("plane").with_values({
        "body.n": 3, "body.rotation": 0.0, "body.center": [0.0, 3.0, 0.0], **_springs(0.0, 0.0),
        "solver.integrator": "implicit-euler", "solver.dt": 1e-3})
    sim = Simulation.from_scene(scene)
    bottom = sim.state.x[:, 1] < sim.state.x[:, 1].min() + 1e-9
    impact = None
    for _ in range(2000):
        before = sim.state.v[bottom, 1].copy()
        sim.step()
        after = sim.state.v[bottom, 1]
        if impact is None and np.all(after > 0):
            impact = -(before + sim.dt * sim.model.gravity[1])
            rebound = after.copy()
            break
    assert impact is not None
    assert np.allclose(rebound, 0.8 * impact, rtol=0.01)


G = 9.8
SLOPE = np.deg2rad(30.0)


def _on_tilted_gravity(friction, dt):
    """An n = 4 cube just above the plane, gravity tilted by SLOPE: a slope without a tilted mesh."""
    return Simulation.from_scene(load_preset("plane").with_values({
        "body.n": 4, "body.rotation": 0.0, "body.center": [0.0, 1.02, 0.0],
        "world.gravity": [G * np.sin(SLOPE), -G * np.cos(SLOPE), 0.0], "contact.friction": friction,
        "solver.integrator": "implicit-euler", "solver.dt": dt}))


@pytest.mark.parametrize("mu", [0.0, 0.3])
def test_coulomb_friction_sliding_acceleration(mu):
    """Gravity tilted by 30 degrees: the settled cube slides at g (sin - mu cos)."""
    sim = _on_tilted_gravity(mu, 1 / 200)
    sim.advance(0.6)  # settle onto the plane
    times, speeds = [], []
    for _ in range(60):
        sim.step(2)
        times.append(sim.time)
        speeds.append(sim.state.v[:, 0].mean())
    acceleration = np.polyfit(times, speeds, 1)[0]
    expected = G * (np.sin(SLOPE) - mu * np.cos(SLOPE))
    assert acceleration == pytest.approx(expected, rel=0.05)


def test_coulomb_friction_sticks_when_mu_is_large():
    sim = _on_tilted_gravity(1.5, 1 / 60)
    sim.advance(1.0)
    layer = sim.state.x[:, 1] < -1.0 + 0.05
    start = sim.state.x[layer].copy()
    sim.advance(2.0)
    moved = np.linalg.norm(sim.state.x[layer] - start, axis=1).max()
    assert layer.sum() == 16
    assert moved < 0.01


@pytest.mark.parametrize("mu", [0.0, 0.3])
def test_contact_impulses_stay_inside_the_coulomb_cone(mu):
    """Without dampers, backward Euler's contact impulse is J = m (v1 - v0) - h (f(x1) + m g):
    on the 45-degree plane its tangential part never exceeds mu times its normal part (none
    without friction), up to the lag of the friction (re-solved until it would change a
    velocity by < 1 mm/s)."""
    scene = load_preset("tilted-plane").with_values({
        "body.n": 4, "body.center": [-5.0, 10.5, 0.0], "body.rotation": 20.0, **_springs(2000.0, 0.0),
        "contact.restitution": 0.0, "contact.friction": mu,
        "solver.integrator": "implicit-euler", "solver.dt": 1 / 60, "solver.newton_tolerance": 1e-6})
    sim = Simulation.from_scene(scene)
    model = sim.model
    normal = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    h = sim.dt
    worst = 0.0
    excess = 0.0
    touched = 0
    for old, new in _steps(sim, 150):
        impulse = _step_impulse(model, old, new, h)
        jn = impulse @ normal
        jt = np.linalg.norm(impulse - jn[:, None] * normal, axis=1)
        pressing = jn > 1e-3 * h * 9.8  # above a thousandth of a particle's weight impulse
        touched += int(pressing.sum())
        if pressing.any():
            if mu > 0.0:
                worst = max(worst, float(np.max(jt[pressing] / (mu * jn[pressing]))))
            # beyond the cone by more than 0.1 % of it plus 1 mm/s of a particle's velocity?
            allowed = 1e-3 * mu * jn[pressing] + model.mass[pressing] * 1e-3
            excess = max(excess, float(np.max(jt[pressing] - mu * jn[pressing] - allowed)))
    assert touched > 100                      # the cube really landed and slid
    assert excess <= 0.0
    assert worst <= 1.05


def test_friction_stays_in_the_cone_under_a_large_contact_face():
    """The default jelly (4 m, 1000 kg, the same material) on a 27^3 lattice dropped 0.35 m
    flat onto the plane: up to a few hundred contacts of 0.05 kg particles, whose stick/slip
    pattern the active-set rounds do not settle within their cap.  At the end of every step
    no pressing contact's tangential impulse may exceed mu times its normal one by more than
    1 % plus 1 mm/s of its particle's velocity (the cone check allows a lagged friction 0.1 %).
    With at most two final solves instead of four, sticking contacts ended up to 17 % outside."""
    scene = load_preset("plane").with_values({
        **same_jelly_values(27), "body.center": [0.0, 2.5, 0.0], "body.velocity": [0.0, 0.0, 0.0],
        "solver.integrator": "implicit-euler", "solver.dt": 1 / 60})
    sim = Simulation.from_scene(scene)
    model = sim.model
    mu = model.contact.friction
    h = sim.dt
    worst = 0.0
    pressed = 0
    for old, new in _steps(sim, 42):
        impulse = _step_impulse(model, old, new, h)
        jn = impulse[:, 1]                      # the plane's normal is +y
        jt = np.linalg.norm(impulse[:, [0, 2]], axis=1)
        pressing = jn > 1e-3 * model.mass * h * 9.8
        pressed = max(pressed, int(pressing.sum()))
        if pressing.any():
            allowed = 1e-2 * mu * jn[pressing] + model.mass[pressing] * 1e-3
            worst = max(worst, float(np.max((jt[pressing] - mu * jn[pressing] - allowed)
                                            / (mu * jn[pressing]))))
    assert pressed > 100                        # a large contact face, not a corner
    assert worst <= 0.0


@pytest.mark.parametrize("preset", ["plane", "bowl", "sphere", "tilted-plane"])
def test_kinetic_friction_does_not_push_particles_along_their_sliding(preset):
    """Coulomb friction opposes sliding. Without dampers a backward Euler step's contact
    impulse is J = m (v1 - v0) - h (f(x1) + m g); at a pressing contact sliding faster than
    1 cm/s its tangential part must not point along the sliding velocity. Allowed: 1 % of
    sliding contact steps, for the lag of the friction over the active-set rounds (now:
    0.1 % on the sphere, none on the plane, in the bowl or on the slope). Turning the
    friction along the sliding velocity instead gave 16 % on the plane and 10 % in the bowl;
    projecting out particles that the final solve left inside the collider, rather than
    making them contacts of the step, gave 2.4-4.2 % on the plane and 5-9 % on the sphere."""
    # J holds every force but the springs' and gravity: the undamped cube folding against
    # itself on the sphere would add its self-contact barrier to the collider's impulse
    sim = Simulation.from_scene(load_preset(preset).with_values({
        **_springs(2000.0, 0.0), "solver.integrator": "implicit-euler", "solver.dt": 1 / 60,
        "body_contact.self_contact": False}))
    model = sim.model
    h = sim.dt
    sliding = pushing = 0
    for old, new in _steps(sim, 180):
        impulse = _step_impulse(model, old, new, h)
        normal, _ = _collider_normals(model, new.x)
        jn = np.einsum("ij,ij->i", impulse, normal)
        jt = impulse - jn[:, None] * normal
        vt = new.v - np.einsum("ij,ij->i", new.v, normal)[:, None] * normal
        speed = np.linalg.norm(vt, axis=1)
        contact = (jn > 1e-3 * h * 9.8) & (speed > 1e-2)
        along = np.einsum("ij,ij->i", jt[contact], vt[contact]) / speed[contact]
        # more than a tenth of J_t along the sliding, and J_t well above the Newton tolerance
        jt_norm = np.linalg.norm(jt[contact], axis=1)
        pushing += int(((along > 0.1 * jt_norm) & (jt_norm > 1e-3)).sum())
        sliding += int(contact.sum())
    assert sliding > 500                          # the cube really slid on its collider
    assert pushing <= 0.01 * sliding


@pytest.mark.parametrize("preset", ["plane", "bowl", "sphere", "tilted-plane"])
def test_contacts_push_and_never_hold_a_particle_down(preset):
    """Signorini's conditions, step by step: a contact impulse only pushes (J . n >= 0) and
    no particle ends a step inside a collider. Without dampers a backward Euler step's
    contact impulse is J = m (v1 - v0) - h (f(x1) + m g); allowed: a pull of 1 mm/s of a
    particle's velocity, ten times the Newton tolerance. Freeing pulling contacts only
    between active-set rounds left 11-21 of these 180 steps in the bowl, on the sphere
    and on the slope ending with contacts pulling by up to 7-9 m/s; anchoring a sticking
    contact on the tangent, not on the curved surface, left it 14 um inside the bowl."""
    # J holds every force but the springs' and gravity: the undamped cube folding against
    # itself would add its self-contact barrier to the collider's impulse
    sim = Simulation.from_scene(load_preset(preset).with_values({
        **_springs(2000.0, 0.0), "solver.integrator": "implicit-euler", "solver.dt": 1 / 60,
        "body_contact.self_contact": False}))
    model = sim.model
    h = sim.dt
    pressed = 0
    for old, new in _steps(sim, 180):
        impulse = _step_impulse(model, old, new, h)
        normal, distance = _collider_normals(model, new.x)
        jn = np.einsum("ij,ij->i", impulse, normal) / model.mass
        assert (-jn).max() <= 1e-3
        assert distance.min() >= -1e-9
        pressed += int((jn > 1e-3).sum())
    assert pressed > 1000  # the cube really landed: contact particle-steps


@pytest.mark.parametrize("tolerance", [1e-4, 1e-3])
def test_sliding_down_the_slope_does_not_depend_on_the_newton_tolerance(tolerance):
    """mu = 0.3 < tan 45: the cube must slide down, whatever the (sensible) Newton tolerance."""
    scene = load_preset("tilted-plane").with_values({
        "solver.integrator": "implicit-euler", "solver.dt": 1 / 60, "solver.newton_tolerance": tolerance})
    sim = Simulation.from_scene(scene)
    sim.advance(3.0)
    com = sim.state.x.mean(axis=0)
    assert com[0] > 10.0 and com[1] < -6.0     # explicit Euler at 1 ms: (11.9, -8.0)


@pytest.mark.parametrize("preset, settle, face", [("plane", 7.0, 100), ("bowl", 16.0, None)])
def test_cube_at_rest_keeps_its_contact_set(preset, settle, face):
    """Static equilibrium is a fixed point of the active set: once the cube rests, all its
    contacts stick, and no contact is pressed, released, revised or turned, step after
    step.  A stick/slip or press/release chatter shows up here as contact changes, each of
    which costs a Newton iteration: in the bowl, particles at the rim of the resting patch
    were seeded from their predicted fall and freed as pulling at every step (60 changes
    a second, 3 Newton iterations a step) until the seed took what held them back."""
    sim = Simulation.from_scene(load_preset(preset).with_values({
        "solver.integrator": "implicit-euler", "solver.dt": 1 / 60}))
    sim.advance(settle)  # lands, bounces (rocks in the bowl) and comes to rest
    model = sim.model
    contacts = sim.integrator.contacts
    modes = contacts.mode.copy()
    changes = sim.stats["contact_changes"]
    newton = sim.stats["newton_iterations"]
    for _ in range(60):
        sim.step()
        assert np.array_equal(contacts.mode, modes)
    kinetic = 0.5 * float(np.sum(model.mass[:, None] * sim.state.v ** 2))
    assert kinetic < 1e-3                                 # J: the 1000 kg cube is at rest
    assert np.count_nonzero(modes) > 0
    assert np.all(modes[modes != 0] == STICK)
    if face is not None:
        assert np.count_nonzero(modes) == face            # the plane: its whole bottom face
    assert sim.stats["contact_changes"] == changes
    assert sim.stats["newton_iterations"] - newton <= 2 * 60  # one round and one final solve
