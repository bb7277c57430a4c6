"""The engines the peers bench steps, each on the lattice of one of our Models (CPU).

Each has ``step(steps)`` and ``positions()`` (N, 3) in m: ``OurSimulation`` (our
``Simulation``), ``NewtonSolver`` (NVIDIA Newton's SolverSemiImplicit or SolverVBD on a
Newton model built from ``PeerLattice``) and ``WarpEuler`` (our explicit Euler as a
hand-written float64 Warp kernel).  warp and newton are imported only when a peer is made,
so this module imports without the ``peers`` extra; ``symplectic_euler`` is the float64
reference for Newton's explicit scheme.
"""
from __future__ import annotations

import numpy as np

from ..core import Simulation
from ..core.spring_forces import internal_forces
from .peer_lattice import spring_coloring


class OurSimulation:
    """Our integrator through ``Simulation``, as the user steps it."""

    def __init__(self, model, integrator, dt, **options):
        self.sim = Simulation(model, integrator, dt, **options)

    def step(self, steps):
        self.sim.step(steps)

    def positions(self):
        return self.sim.state.x.copy()


def newton_model(lattice, colored: bool):
    """A Newton model (CPU) of ``lattice``'s particles and springs; ``colored`` adds the
    spring colouring that SolverVBD needs."""
    import newton
    import warp as wp

    builder = newton.ModelBuilder(up_axis=newton.Axis.Y, gravity=tuple(lattice.gravity))
    # radius 0: no particle-particle contact, which our lattice does not have either
    builder.add_particles([tuple(p) for p in lattice.positions], [tuple(v) for v in lattice.velocities],
                          lattice.mass.tolist(), radius=[0.0] * lattice.num_particles)
    for (a, b), k, d in zip(lattice.ends, lattice.stiffness, lattice.damping):
        builder.add_spring(int(a), int(b), float(k), float(d), 0.0)
    if colored:
        builder.particle_color_groups = spring_coloring(lattice.num_particles, lattice.ends)
    model = builder.finalize(device="cpu")
    # our rest lengths, not the builder's float32 recomputation from the positions
    model.spring_rest_length.assign(wp.array(lattice.rest_length.astype(np.float32), device="cpu"))
    model.particle_grid = None
    return model


def captured_graph(wp, body):
    """A Warp graph of ``body()`` replayed by the returned callable (launches without Python
    in between, as a CUDA graph does on the GPU), or ``body`` itself where capture fails."""
    try:
        with wp.ScopedCapture(device="cpu") as capture:
            body()
    except Exception:  # an older Warp without CPU capture: plain launches, still correct
        return body, "launches"
    return (lambda: wp.capture_launch(capture.graph)), "graph"


class NewtonSolver:
    """One Newton solver on our lattice: two ping-pong states, stepped two at a time."""

    def __init__(self, lattice, dt, solver: str, iterations: int = 10):
        import newton
        import warp as wp

        self.wp = wp
        colored = solver == "vbd"
        self.model = newton_model(lattice, colored)
        if colored:
            self.solver = newton.solvers.SolverVBD(self.model, iterations=iterations)
        else:
            self.solver = newton.solvers.SolverSemiImplicit(self.model)
        self.a, self.b = self.model.state(), self.model.state()
        self.dt = dt
        self._pair()  # first steps outside the graph: kernels load, buffers settle
        self.replay, self.launch_mode = captured_graph(wp, self._pair)
        self.reset()

    def _pair(self):
        self.solver.step(self.a, self.b, None, None, self.dt)
        self.solver.step(self.b, self.a, None, None, self.dt)

    def reset(self):
        """Back to the model's initial positions and velocities."""
        self.wp.copy(self.a.particle_q, self.model.particle_q)
        self.wp.copy(self.a.particle_qd, self.model.particle_qd)

    def step(self, steps):
        if steps % 2:
            raise ValueError("Newton's states alternate: step an even number of times")
        for _ in range(steps // 2):
            self.replay()
        self.wp.synchronize()

    def positions(self):
        return self.a.particle_q.numpy().astype(np.float64)


def _warp_kernels():
    import warp as wp

    @wp.kernel
    def spring_forces(x: wp.array(dtype=wp.vec3d), v: wp.array(dtype=wp.vec3d),
                      ends: wp.array(dtype=wp.int32), rest: wp.array(dtype=wp.float64),
                      stiffness: wp.array(dtype=wp.float64), damping: wp.array(dtype=wp.float64),
                      force: wp.array(dtype=wp.vec3d)):
        s = wp.tid()
        a = ends[2 * s]
        b = ends[2 * s + 1]
        d = x[a] - x[b]
        length = wp.length(d)
        inv = wp.float64(0.0)
        if length > wp.float64(0.0):
            inv = wp.float64(1.0) / length
        u = d * inv
        closing = wp.dot(v[a] - v[b], u)
        f = u * (-stiffness[s] * (length - rest[s]) - damping[s] * closing)
        wp.atomic_add(force, a, f)
        wp.atomic_sub(force, b, f)

    @wp.kernel
    def euler_update(x: wp.array(dtype=wp.vec3d), v: wp.array(dtype=wp.vec3d),
                     force: wp.array(dtype=wp.vec3d), inv_mass: wp.array(dtype=wp.float64),
                     gravity: wp.vec3d, dt: wp.float64):
        i = wp.tid()
        a = force[i] * inv_mass[i] + gravity
        x[i] = x[i] + v[i] * dt
        v[i] = v[i] + a * dt

    return spring_forces, euler_update


class WarpEuler:
    """Our explicit Euler as two Warp kernels in float64: scatter the springs, update."""

    def __init__(self, lattice, dt):
        import warp as wp

        self.wp = wp
        self.forces_kernel, self.update_kernel = _warp_kernels()
        arr = lambda a, t: wp.array(a, dtype=t, device="cpu")  # noqa: E731
        self.x = arr(lattice.positions, wp.vec3d)
        self.v = arr(lattice.velocities, wp.vec3d)
        self.force = wp.zeros(lattice.num_particles, dtype=wp.vec3d, device="cpu")
        self.spring_args = [arr(lattice.spring_indices, wp.int32), arr(lattice.rest_length, wp.float64),
                            arr(lattice.stiffness, wp.float64), arr(lattice.damping, wp.float64)]
        self.inv_mass = arr(1.0 / lattice.mass, wp.float64)
        self.gravity = wp.vec3d(*lattice.gravity)
        self.dt = wp.float64(dt)
        self.springs, self.particles = lattice.num_springs, lattice.num_particles

        self.x0, self.v0 = self.x.numpy(), self.v.numpy()
        self.replay, self.launch_mode = captured_graph(wp, self._step)
        self.reset()

    def _step(self):
        wp = self.wp
        self.force.zero_()
        wp.launch(self.forces_kernel, dim=self.springs, device="cpu",
                  inputs=[self.x, self.v, *self.spring_args, self.force])
        wp.launch(self.update_kernel, dim=self.particles, device="cpu",
                  inputs=[self.x, self.v, self.force, self.inv_mass, self.gravity, self.dt])

    def reset(self):
        self.x.assign(self.x0)
        self.v.assign(self.v0)

    def step(self, steps):
        for _ in range(steps):
            self.replay()
        self.wp.synchronize()

    def positions(self):
        return self.x.numpy().astype(np.float64)


def symplectic_euler(model, steps: int, dt: float, state=None) -> np.ndarray:
    """Positions after ``steps`` of v1 = v0 + h a(x0, v0), x1 = x0 + h v1 on our float64 forces
    (Newton's SolverSemiImplicit's scheme) from ``state`` (default: the initial state), for
    checking Newton's lattice against ours."""
    state = model.initial_state() if state is None else state
    x, v = state.x, state.v
    inv_mass = (1.0 / model.mass)[:, None]
    force = np.zeros_like(x)
    for _ in range(steps):
        internal_forces(model, x, v, out=force)
        v = v + dt * (force * inv_mass + model.gravity)
        x = x + dt * v
    return x
