"""Contact response shared by every integrator: no penetration, restitution, Coulomb friction.

The response works on velocities at the end of a step, per particle and per collider:

* the approaching normal velocity ``v_n < 0`` is reflected to ``-e v_n`` when the
  approach is faster than ``restitution_threshold`` and removed otherwise (so a resting
  particle, which gains only ``g dt`` of approach per step, stays put instead of chattering);
* the normal velocity change ``dv_n`` is the normal impulse per unit mass, and the
  tangential velocity is reduced by at most ``mu dv_n`` (Coulomb): a particle sticks
  when that is enough to stop it;
* a contacting particle's position follows its corrected velocity, ``x = x0 + dt v``,
  so a sticking particle does not creep, and is then lifted out of any penetration.

Explicit integrators call ``resolve_contacts`` after their update.  Implicit Euler
resolves non-penetration and Coulomb friction inside its Newton solve, with the same
rules as constraints (see ``implicit_euler``), and shares ``restitution_velocity``.
"""
from __future__ import annotations

import numpy as np


def restitution_velocity(vn, approach, contact):
    """Normal velocity (m/s) after restitution: at least ``-e * approach`` for a fast approach.

    vn: normal velocity after an inelastic contact (>= 0 or whatever the springs give).
    approach: normal velocity before any contact impulse (negative when approaching).
    """
    bouncing = -approach > contact.restitution_threshold
    return np.where(bouncing, np.maximum(vn, -contact.restitution * approach), vn)


def coulomb_restitution(normal, v, approach, contact):
    """Velocities (k, 3) after restitution and Coulomb friction.

    normal: (k, 3) unit normals into free space.  v: (k, 3) velocities with the
    normal part already made non-approaching (inelastic).  approach: (k,) normal
    velocity before any contact impulse (m/s, negative when approaching).
    """
    vn = np.einsum("ij,ij->i", v, normal)
    vn_new = restitution_velocity(vn, approach, contact)
    impulse = np.maximum(vn_new - approach, 0.0)  # normal impulse per unit mass, m/s
    tangential = v - vn[:, None] * normal
    speed = np.linalg.norm(tangential, axis=1)
    # Coulomb: the tangential impulse is at most mu times the normal impulse
    keep = np.where(speed > 0.0, np.maximum(0.0, 1.0 - contact.friction * impulse /
                                            np.maximum(speed, 1e-300)), 0.0)
    return tangential * keep[:, None] + vn_new[:, None] * normal


def resolve_contacts(model, x0, x, v, dt):
    """Apply contact in place to the end-of-step positions ``x`` and velocities ``v``.

    A particle is in contact with a collider when it ends the step within the
    tolerance of it while approaching it, or inside it.
    """
    contact = model.contact
    for collider in model.colliders:
        phi = collider.signed_distance(x, x0)
        near = phi < contact.tolerance
        if not near.any():
            continue
        idx = np.flatnonzero(near)
        normal = collider.normals(x[idx])
        approach = np.einsum("ij,ij->i", v[idx], normal)
        hit = (approach < 0.0) | (phi[idx] < 0.0)
        if not hit.any():
            continue
        idx, normal, approach = idx[hit], normal[hit], approach[hit]
        inelastic = v[idx] - np.minimum(approach, 0.0)[:, None] * normal
        # the unclamped approach: a particle already separating needs (and gets) no normal impulse,
        # hence no friction impulse either
        v_new = coulomb_restitution(normal, inelastic, approach, contact)
        # tangentially the position follows the corrected velocity (a sticking particle does not
        # creep); normally it stays where the integrator put it, lifted onto the surface if inside.
        # Putting it at x0 + dt v instead lifts a bouncing particle above where it started the
        # step while its neighbours moved on, which compresses their springs (energy injection)
        x_new = x0[idx] + dt * v_new
        target = np.maximum(phi[idx], 0.0)
        depth = collider.signed_distance(x_new, x0[idx])
        shift = np.where(np.isfinite(depth), target - depth, 0.0)  # inf: left the bowl over the rim
        x_new += shift[:, None] * collider.normals(x_new)
        x[idx] = x_new
        v[idx] = v_new


def max_penetration(model, x) -> float:
    """Deepest penetration (m) of any particle into any collider, 0 if none."""
    deepest = 0.0
    for collider in model.colliders:
        phi = collider.signed_distance(x)
        if phi.size:
            deepest = max(deepest, float(-np.min(phi)))
    return deepest
