"""Compiled per-particle loops of the explicit methods' contact (``contact``), one per collider kind.

A collider is a ``kind`` (``PLANE``, ``SPHERE``, ``BOWL``) and a flat parameter array
(``colliders.*.kernel``); ``CONSTRAIN[kind]`` and ``IMPACTS[kind]`` are the loops compiled for
that kind.  Every stage of every explicit step calls one, so each is compiled for its kind
rather than branching per particle (the costs: docs/benchmarks.md, "Other measured facts").
``CONSTRAIN_THREADED`` and ``IMPACTS_THREADED`` spread the particles over the threads in
chunks; each particle's update reads and writes only its own rows, so the bits are the same.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .contact_law import coulomb_tangential, normal_velocity_after
from .parallel import CHUNK

PLANE, SPHERE, BOWL = 0, 1, 2


@njit(inline="always")
def _geometry(kind, p, x, x0, i):
    """Signed distance (m, +inf where the collider does not apply) and unit normal into free space."""
    if kind == PLANE:
        phi = (x[i, 0] - p[0]) * p[3] + (x[i, 1] - p[1]) * p[4] + (x[i, 2] - p[2]) * p[5]
        return phi, p[3], p[4], p[5]
    dx = x[i, 0] - p[0]
    dy = x[i, 1] - p[1]
    dz = x[i, 2] - p[2]
    r = math.sqrt(dx * dx + dy * dy + dz * dz)
    if kind == SPHERE:
        if r > 0.0:
            return r - p[3], dx / r, dy / r, dz / r
        return r - p[3], 0.0, 1.0, 0.0
    # bowl: inside a shell, below its rim; within its thickness outside, or anywhere
    # outside for a particle that started the step inside (no tunnelling)
    phi = p[3] - r
    reach = r <= p[3] + p[4]
    if not reach:
        ex = x0[i, 0] - p[0]
        ey = x0[i, 1] - p[1]
        ez = x0[i, 2] - p[2]
        reach = math.sqrt(ex * ex + ey * ey + ez * ez) <= p[3] and x0[i, 1] <= p[1]
    if x[i, 1] > p[1] or not reach:
        phi = math.inf
    if r > 0.0:
        return phi, -dx / r, -dy / r, -dz / r
    return phi, 0.0, 1.0, 0.0


@njit(inline="always")
def _constrain(kind, p, x, v, a, x0, dt, mu, touch, lo, hi):
    """Add the touching particles' contact forces per mass to ``a`` in place (see ``contact``),
    for the particles in [lo, hi)."""
    # a multiplication in the loop, not a division: with the division the loop cost 20 ns per
    # particle even where no particle touches (1000 particles: 19 us against 2 us)
    inv_dt = 1.0 / dt
    leaving = touch * inv_dt
    for i in range(lo, hi):
        phi, n0, n1, n2 = _geometry(kind, p, x, x0, i)
        if not phi <= touch:
            continue
        vn = v[i, 0] * n0 + v[i, 1] * n1 + v[i, 2] * n2
        if vn > leaving:
            continue  # leaving: free
        an = a[i, 0] * n0 + a[i, 1] * n1 + a[i, 2] * n2
        push = max(-an, 0.0)
        s0 = -(v[i, 0] - vn * n0) * inv_dt - (a[i, 0] - an * n0)
        s1 = -(v[i, 1] - vn * n1) * inv_dt - (a[i, 1] - an * n1)
        s2 = -(v[i, 2] - vn * n2) * inv_dt - (a[i, 2] - an * n2)
        scale = coulomb_tangential(math.sqrt(s0 * s0 + s1 * s1 + s2 * s2), push, mu)
        a[i, 0] += push * n0 + scale * s0
        a[i, 1] += push * n1 + scale * s1
        a[i, 2] += push * n2 + scale * s2


@njit(inline="always")
def _impacts(kind, p, x0, v0, x, v, dt, restitution, mu, threshold, lo, hi):
    """Resolve the particles in [lo, hi) that end the step inside the collider, in place;
    returns how many."""
    count = 0
    for i in range(lo, hi):
        phi, n0, n1, n2 = _geometry(kind, p, x, x0, i)
        if not phi < 0.0:
            continue
        count += 1
        approach = v0[i, 0] * n0 + v0[i, 1] * n1 + v0[i, 2] * n2
        vn = v[i, 0] * n0 + v[i, 1] * n1 + v[i, 2] * n2
        vn_new = normal_velocity_after(vn, max(-approach, 0.0), restitution, threshold)
        t0 = v[i, 0] - vn * n0
        t1 = v[i, 1] - vn * n1
        t2 = v[i, 2] - vn * n2
        keep = 1.0 - coulomb_tangential(math.sqrt(t0 * t0 + t1 * t1 + t2 * t2), vn_new - vn, mu)
        # the tangential velocity change moves the position over the step; the normal
        # position is only lifted onto the surface
        x[i, 0] += dt * (keep - 1.0) * t0
        x[i, 1] += dt * (keep - 1.0) * t1
        x[i, 2] += dt * (keep - 1.0) * t2
        v[i, 0] = keep * t0 + vn_new * n0
        v[i, 1] = keep * t1 + vn_new * n1
        v[i, 2] = keep * t2 + vn_new * n2
        depth, m0, m1, m2 = _geometry(kind, p, x, x0, i)
        if depth < 0.0:
            x[i, 0] -= depth * m0
            x[i, 1] -= depth * m1
            x[i, 2] -= depth * m2
    return count


def _specialise(kind):
    """The two loops compiled for one collider kind (a constant, so the other kinds' code goes)."""

    @njit(cache=True, nogil=True)
    def constrain(p, x, v, a, x0, dt, mu, touch):
        _constrain(kind, p, x, v, a, x0, dt, mu, touch, 0, x.shape[0])

    @njit(cache=True, nogil=True)
    def impacts(p, x0, v0, x, v, dt, restitution, mu, threshold):
        return _impacts(kind, p, x0, v0, x, v, dt, restitution, mu, threshold, 0, x.shape[0])

    @njit(cache=True, nogil=True, parallel=True)
    def constrain_threaded(p, x, v, a, x0, dt, mu, touch):
        n = x.shape[0]
        for c in prange((n + CHUNK - 1) // CHUNK):
            _constrain(kind, p, x, v, a, x0, dt, mu, touch, c * CHUNK, min(n, c * CHUNK + CHUNK))

    @njit(cache=True, nogil=True, parallel=True)
    def impacts_threaded(p, x0, v0, x, v, dt, restitution, mu, threshold):
        n = x.shape[0]
        chunks = (n + CHUNK - 1) // CHUNK
        counts = np.empty(chunks, dtype=np.int64)
        for c in prange(chunks):
            counts[c] = _impacts(kind, p, x0, v0, x, v, dt, restitution, mu, threshold,
                                 c * CHUNK, min(n, c * CHUNK + CHUNK))
        return counts.sum()

    return constrain, impacts, constrain_threaded, impacts_threaded


CONSTRAIN, IMPACTS, CONSTRAIN_THREADED, IMPACTS_THREADED = zip(
    *(_specialise(kind) for kind in (PLANE, SPHERE, BOWL)))
