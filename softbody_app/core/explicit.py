"""The classical explicit methods on the full state y = (x, v), y' = (v, a(x, v)).

Each takes a state to the next with the forces of the model and then applies the
shared contact response (``contact.resolve_contacts``) to the end of the step.
Contact is not seen by the intermediate stages, so near a contact every method is
first order; away from contact they keep their classical orders 1, 2 and 4.
"""
from __future__ import annotations

import numpy as np

from .contact import resolve_contacts
from .model import State
from .pins import Pins
from .spring_forces import internal_forces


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
        internal_forces(self.model, x, v, out=self.force)
        if self.grab is not None:
            self.grab.add_force(x, v, self.force)
        self.evaluations += 1
        a = self.force * self.inv_mass + self.model.gravity
        self.pins.zero_rows(a)
        return a


class _ExplicitMethod:
    """Shared by the explicit methods: the force buffers and the contact at the step end."""

    name = ""
    order = 0

    def __init__(self, model):
        self.model = model
        self.accel = Accelerations(model)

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

    def _finish(self, state: State, x, v, dt: float) -> State:
        resolve_contacts(self.model, state.x, x, v, dt)
        self.accel.pins.hold(x, v, state.x)  # contact must not move a pinned particle either
        return State(x, v, state.t + dt)


class ExplicitEuler(_ExplicitMethod):
    """x1 = x0 + h v0, v1 = v0 + h a(x0, v0).  Order 1."""

    name = "explicit-euler"
    order = 1

    def step(self, state: State, dt: float) -> State:
        a = self.accel(state.x, state.v)
        return self._finish(state, state.x + dt * state.v, state.v + dt * a, dt)


class Midpoint(_ExplicitMethod):
    """Explicit midpoint: evaluate the slope at the half step.  Order 2."""

    name = "midpoint"
    order = 2

    def step(self, state: State, dt: float) -> State:
        half = 0.5 * dt
        a0 = self.accel(state.x, state.v)
        vm = state.v + half * a0
        am = self.accel(state.x + half * state.v, vm)
        return self._finish(state, state.x + dt * vm, state.v + dt * am, dt)


class RK4(_ExplicitMethod):
    """Classical fourth-order Runge-Kutta.  Order 4."""

    name = "rk4"
    order = 4

    def step(self, state: State, dt: float) -> State:
        h = dt
        x0, v0 = state.x, state.v
        k1x, k1v = v0, self.accel(x0, v0)
        k2x = v0 + 0.5 * h * k1v
        k2v = self.accel(x0 + 0.5 * h * k1x, k2x)
        k3x = v0 + 0.5 * h * k2v
        k3v = self.accel(x0 + 0.5 * h * k2x, k3x)
        k4x = v0 + h * k3v
        k4v = self.accel(x0 + h * k3x, k4x)
        x = x0 + (h / 6.0) * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        v = v0 + (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        return self._finish(state, x, v, dt)
