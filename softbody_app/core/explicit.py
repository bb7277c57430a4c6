"""The classical explicit methods on the full state y = (x, v), y' = (v, a(x, v)).

Contact is part of the right-hand side: every stage's accelerations carry the contact
forces of the particles touching a collider (``contact.constrain_accelerations``), and
impacts are resolved at the end of the step (``contact.resolve_contacts``).  So every
stage sees the contact, a resting body stays at rest at its static equilibrium, and the
contact error vanishes with dt (first order through impacts and stick-slip changes; away
from contact the methods keep their classical orders 1, 2 and 4).
"""
from __future__ import annotations

import numpy as np

from . import parallel
from .body_contact import BodyContact, has_several_bodies
from .contact import constrain_accelerations, resolve_contacts
from .model import State
from .pins import Pins
from .spring_forces import internal_accelerations, internal_forces
from . import surface_contact


class Accelerations:
    """a(x, v) = f(x, v) / m + g in m/s^2, with the force buffer allocated once.

    f includes the grab spring's force (``grab``, a ``GrabSpring`` or None); a pinned
    particle's acceleration is zero (``pins``), so it stays put in every stage.
    """

    def __init__(self, model):
        self.model = model
        self.inv_mass = (1.0 / model.mass)[:, None]
        self.force = np.zeros((model.num_particles, 3))
        self.evaluations = 0
        self.pins = Pins(model.num_particles)
        self.grab = None

    def __call__(self, x, v):
        self.evaluations += 1
        if self.grab is None:  # forces and accelerations in one pass over the threads
            a = internal_accelerations(self.model, x, v, self.inv_mass, self.force, np.empty_like(self.force))
        else:
            internal_forces(self.model, x, v, out=self.force)
            self.grab.add_force(x, v, self.force)
            a = parallel.accelerations(self.force, self.inv_mass, self.model.gravity)
        self.pins.zero_rows(a)
        return a

    def into(self, x, v, out) -> None:
        """The same accelerations written into ``out`` (N, 3), allocating nothing."""
        internal_forces(self.model, x, v, out=self.force)
        if self.grab is not None:
            self.grab.add_force(x, v, self.force)
        self.evaluations += 1
        parallel.accelerations_into(self.force, self.inv_mass, self.model.gravity, out)
        self.pins.zero_rows(out)


class _ExplicitMethod:
    """Shared by the explicit methods: the right-hand side with contact, the impacts at the end."""

    name = ""
    order = 0

    def __init__(self, model):
        self.model = model
        self.accel = Accelerations(model)
        #: body-on-body impacts (``body_contact``), only for a model of several bodies
        self.body_contact = BodyContact(model) if has_several_bodies(model) else None
        #: collider contact on the drawn surfaces of sphere and mesh bodies (None without one)
        self.surface = surface_contact.for_model(model)

    # the user's hand: set by ``Simulation`` (grab, pin), read by the force evaluations
    @property
    def pins(self) -> Pins:
        return self.accel.pins

    @pins.setter
    def pins(self, pins: Pins) -> None:
        self.accel.pins = pins

    @property
    def grab(self):
        return self.accel.grab

    @grab.setter
    def grab(self, grab) -> None:
        self.accel.grab = grab

    def _slope(self, x, v, x0, dt):
        """a(x, v) with the contact forces of the touching particles (m/s^2)."""
        a = self.accel(x, v)
        if self.model.colliders:
            constrain_accelerations(self.model, x, v, a, x0, dt)
            if self.surface is not None:
                self.surface.constrain(x, v, a, x0, dt)
                self.accel.pins.zero_rows(a)  # a vertex force must not move a pinned particle
        return a

    def _finish(self, state: State, x, v, dt: float) -> State:
        resolve_contacts(self.model, state.x, state.v, x, v, dt)
        if self.surface is not None:
            self.surface.resolve(state.x, state.v, x, v, dt)
        if self.body_contact is not None:
            # colliders, then bodies, then colliders again for a particle that a body pushed
            # into one (a cube on a cube on the plane): a collider pass leaves a particle it
            # already resolved unchanged (its normal velocity is already the target)
            pins = self.accel.pins
            self.body_contact.resolve(state.x, state.v, x, v, dt, pins.mask if pins else None)
            if self.model.colliders:
                resolve_contacts(self.model, state.x, state.v, x, v, dt)
        self.accel.pins.hold(x, v, state.x)  # contact must not move a pinned particle either
        return State(x, v, state.t + dt)


class ExplicitEuler(_ExplicitMethod):
    """x1 = x0 + h v0, v1 = v0 + h a(x0, v0).  Order 1."""

    name = "explicit-euler"
    order = 1

    def step(self, state: State, dt: float) -> State:
        a = self._slope(state.x, state.v, state.x, dt)
        return self._finish(state, parallel.axpy(state.x, dt, state.v), parallel.axpy(state.v, dt, a), dt)


class Midpoint(_ExplicitMethod):
    """Explicit midpoint: evaluate the slope at the half step.  Order 2."""

    name = "midpoint"
    order = 2

    def step(self, state: State, dt: float) -> State:
        half = 0.5 * dt
        x0 = state.x
        a0 = self._slope(x0, state.v, x0, dt)
        vm = parallel.axpy(state.v, half, a0)
        am = self._slope(parallel.axpy(x0, half, state.v), vm, x0, dt)
        return self._finish(state, parallel.axpy(x0, dt, vm), parallel.axpy(state.v, dt, am), dt)


class RK4(_ExplicitMethod):
    """Classical fourth-order Runge-Kutta.  Order 4."""

    name = "rk4"
    order = 4

    def step(self, state: State, dt: float) -> State:
        h = dt
        x0, v0 = state.x, state.v
        k1x, k1v = v0, self._slope(x0, v0, x0, h)
        # the stage sums on the threads in use, with numpy's order of operations
        axpy = parallel.axpy
        k2x = axpy(v0, 0.5 * h, k1v)
        k2v = self._slope(axpy(x0, 0.5 * h, k1x), k2x, x0, h)
        k3x = axpy(v0, 0.5 * h, k2v)
        k3v = self._slope(axpy(x0, 0.5 * h, k2x), k3x, x0, h)
        k4x = axpy(v0, h, k3v)
        k4v = self._slope(axpy(x0, h, k3x), k4x, x0, h)
        x = parallel.rk4_sum(x0, h / 6.0, k1x, k2x, k3x, k4x)
        v = parallel.rk4_sum(v0, h / 6.0, k1v, k2v, k3v, k4v)
        return self._finish(state, x, v, dt)
