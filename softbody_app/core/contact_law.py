"""The contact law, written once: normal restitution and the Coulomb cap, for every contact path.

Collider impacts (``contact_kernels``), implicit Euler's collider rebounds
(``implicit_contacts``), the explicit body impulses (``body_contact_kernels``) and implicit
Euler's body rebounds (``implicit_body_contacts``) all ask these functions; none repeats the
sums.  They are numba ``@njit`` scalar functions, callable from compiled kernels and, one value
at a time, from Python; ``rebound_speeds`` is the vectorized form for numpy code.

**Restitution.** An impact with approach speed ``v`` (m/s, the normal speed into the surface
at the start of the step) leaves at ``e(v) v``, with a restitution coefficient that rises
continuously from 0 to ``e``::

    e(v) = e * s((v - v_th) / v_th),    s(u) = 0 (u <= 0),  3u^2 - 2u^3 (0 < u < 1),  1 (u >= 1)

* at or below the threshold ``v_th`` the impact is inelastic: a resting particle that gains a
  few steps of gravity, ``g h``, into the surface never bounces (``v_th`` is chosen above it);
* from ``2 v_th`` up the rebound is exactly ``e v``, the classical Newton law;
* in between the smoothstep ``s`` joins the two with a continuous slope: ``v e(v)`` is C1 in
  ``v`` (slope 0 at ``v_th``, ``e`` at ``2 v_th``) and Lipschitz with constant 2.97 e, so an
  O(h) error in the approach speed is an O(h) error in the rebound.  The step of the old rule
  (``e v`` just above ``v_th``, nothing just below) turned the O(h) error of the approach into
  an O(1) one for every particle whose approach fell near ``v_th``, which is why the tilted
  drop converged at order 0.47 (explicit Euler) and 0.77 (midpoint).
* ``v e(v) <= e v`` everywhere: the law never returns more than Newton's rebound, so it
  removes at least the energy the classical law removes.

This is the low-speed behaviour real restitution curves show (an impact too slow to escape
the surface's damping and adhesion sticks, e.g. Thornton and Ning 1998's sticking velocity),
with the square root of their adhesive form replaced by a smooth polynomial ramp so that the
rebound stays Lipschitz in the approach speed.

**Coulomb.** ``coulomb_tangential`` is the friction cap: of a tangential velocity change that
would stop the slip, the part the cone ``|dv_t| <= mu dv_n`` allows.  Every path expresses both
changes in the same units (a velocity change per effective mass, or per step an acceleration).
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def restitution_coefficient(approach, restitution, threshold):
    """The effective coefficient e(v) (dimensionless, 0..restitution) for an approach speed (m/s).

    0 at or below ``threshold`` (m/s), ``restitution`` from twice the threshold up, a smoothstep
    between.  A threshold of 0 gives ``restitution`` for every approach.
    """
    if not approach > threshold:
        return 0.0
    if threshold <= 0.0:
        return restitution
    u = (approach - threshold) / threshold
    if u >= 1.0:
        return restitution
    return restitution * u * u * (3.0 - 2.0 * u)


@njit(cache=True, nogil=True)
def rebound_speed(approach, restitution, threshold):
    """Outgoing normal speed (m/s, >= 0) after an impact that approached at ``approach`` (m/s, >= 0).

    ``e(v) v`` (``restitution_coefficient``): continuous in ``approach``, 0 for a resting
    contact (``approach <= threshold``), ``restitution * approach`` from twice the threshold
    up, and never above ``restitution * approach``.
    """
    return restitution_coefficient(approach, restitution, threshold) * approach


@njit(cache=True, nogil=True)
def normal_velocity_after(vn, approach, restitution, threshold):
    """Normal velocity (m/s) after an impact: the solve's ``vn`` made non-approaching and raised
    to the rebound of the approach speed ``approach`` (m/s, >= 0, at the start of the step)."""
    return max(vn, 0.0, rebound_speed(approach, restitution, threshold))


@njit(cache=True, nogil=True)
def coulomb_tangential(vt, normal_impulse, mu):
    """The fraction (0..1) of a tangential velocity change of size ``vt`` that Coulomb allows.

    vt: the size of the tangential change that would stop the slip (m/s, or m/s^2 per stage);
    normal_impulse: the normal change in the same units (>= 0 pushes apart); mu: the friction
    coefficient.  The change is cut to the cone ``|dv_t| <= mu dv_n``: 1 while it fits (the
    slip stops: sticking), ``mu dv_n / vt`` beyond it (sliding), 0 without a normal push.
    """
    if not normal_impulse > 0.0 or not mu > 0.0:
        return 0.0
    cap = mu * normal_impulse
    if vt <= cap:
        return 1.0
    return cap / vt


@njit(cache=True, nogil=True)
def rebound_speeds(approach, restitution, threshold):
    """``rebound_speed`` over an array of approach speeds (m/s), for numpy callers."""
    out = np.empty(approach.shape[0])
    for i in range(approach.shape[0]):
        out[i] = rebound_speed(approach[i], restitution, threshold)
    return out


@njit(cache=True, nogil=True)
def coulomb_fractions(vt, normal_impulse, mu):
    """``coulomb_tangential`` over arrays of tangential and normal changes, for numpy callers."""
    out = np.empty(vt.shape[0])
    for i in range(vt.shape[0]):
        out[i] = coulomb_tangential(vt[i], normal_impulse[i], mu)
    return out
