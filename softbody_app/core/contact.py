"""Contact shared by every integrator: no penetration, restitution, Coulomb friction.

Two parts, neither with a dt-independent band, so that the contact error vanishes with dt
(the maths and the measured orders: docs/contact.md):

* **persistent contact inside every stage** (``constrain_accelerations``, the explicit
  methods call it in each right-hand side): a particle touching a collider and not leaving
  it has the inward part of its normal acceleration removed, the normal force per mass
  ``lambda_n = max(0, -a.n)``, and Coulomb friction ``lambda_t`` of magnitude at most
  ``mu lambda_n``: the force that would stop its sliding within the step, cut to the cone.
  A resting body's steps then keep it exactly at rest, and every stage sees the contact;
* **impacts at the end of the step** (``resolve_contacts``): a particle that ends the step
  inside a collider is put back on its surface and gets an impulse: its normal velocity is
  made non-approaching and raised to the rebound of its approach (``contact_law``: 0 for a
  slow approach, ``e`` times a fast one, continuous between), and its tangential velocity
  loses at most ``mu`` times the normal impulse.  The approach is the normal velocity at the START of the step,
  ``v0.n``, the same rule in every integrator: one step of gravity, ``g dt``, never turns
  into a bounce, and the difference from the velocity at the impact vanishes with dt.

Implicit Euler resolves non-penetration and Coulomb friction inside its Newton solve
(``implicit_contacts``) and shares the rebound law (``contact_law``).
"""
from __future__ import annotations

import numpy as np

from . import contact_kernels, parallel

#: m: a particle this close to a collider is touching it.  Only round-off: the step-end
#: projection puts a particle on the surface to ~1e-15 m, and a miss would leave a resting
#: particle's first stage unconstrained (a sag error of first order in dt)
TOUCH_DISTANCE = 1e-9


def constrain_accelerations(model, x, v, a, x0, dt):
    """Add the contact forces per mass of the touching particles to ``a`` (m/s^2), in place.

    x, v: a stage's positions and velocities; x0: the step's start (for the bowl's reach);
    dt: the step (s).  A particle touches when it is within ``TOUCH_DISTANCE`` of a
    collider (or inside) and not leaving it faster than ``TOUCH_DISTANCE`` per step.
    Normal: the inward acceleration is removed, ``lambda_n = max(0, -a.n)``.  Tangential:
    the friction that would bring its tangential velocity to rest within the step,
    ``-(v_t / dt + a_t)``, cut to the Coulomb disk of radius ``mu lambda_n``; as dt -> 0 it
    is Coulomb friction (sliding: ``mu lambda_n`` against the slip; sticking: whatever
    holds the particle, up to the cone).
    """
    mu = model.contact.friction
    kernels = contact_kernels.CONSTRAIN_THREADED if parallel.threaded() else contact_kernels.CONSTRAIN
    for collider in model.colliders:
        kind, parameters = collider.kernel
        kernels[kind](parameters, x, v, a, x0, dt, mu, TOUCH_DISTANCE)


def resolve_contacts(model, x0, v0, x, v, dt) -> int:
    """Impacts at the end of a step, in place on the end-of-step positions ``x`` and velocities ``v``.

    x0, v0: the step's start.  A particle that ends the step inside a collider gets an
    impulse: its normal velocity becomes ``max(v.n, 0)``, raised to the rebound of the
    approach ``-v0.n`` (``contact_law.rebound_speed``), and its
    tangential velocity loses at most mu times that normal impulse (a particle sticks
    when that is enough).  Its tangential position moves by dt times that tangential
    velocity change (a particle stopped by friction does not creep); normally it is only
    lifted onto the surface (lifting it by dt times the rebound as well put it above its
    neighbours and compressed their springs: energy injection).  Returns the number of
    impacts.
    """
    c = model.contact
    count = 0
    kernels = contact_kernels.IMPACTS_THREADED if parallel.threaded() else contact_kernels.IMPACTS
    for collider in model.colliders:
        kind, parameters = collider.kernel
        count += kernels[kind](parameters, x0, v0, x, v, dt, c.restitution,
                                               c.friction, c.restitution_threshold)
    return count


def max_penetration(model, x) -> float:
    """Deepest penetration (m) of any particle into any collider, 0 if none."""
    deepest = 0.0
    for collider in model.colliders:
        phi = collider.signed_distance(x)
        if phi.size:
            deepest = max(deepest, float(-np.min(phi)))
    return deepest
