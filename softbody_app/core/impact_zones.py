"""The fail-safe of the swept contact: rigid impact zones (Provot 1997; Bridson et al. 2002;
Harmon et al. 2008, "Robust treatment of simultaneous collisions").

Where the impulse passes leave entries, the particles of each colliding row are merged into
zones (union-find over particles, kept across rounds, so zones only grow), and each zone
moves over the step as one rigid body with the linear and angular momentum its particles
had: u_i = V + omega x r_i about the zone's centre of mass at the step's start, for both
the step's average velocity (x1 = x0 + dt u) and the end velocity.  A rigid motion is
the M-orthogonal projection of the velocities onto the zone's rigid motions, so it keeps
momentum and never adds kinetic energy.  The caller detects again and merges the new
entries, and in its last rounds asks for translation only (``rotate`` False): a zone that
only translates keeps its start configuration exactly, so nothing inside it can cross.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(inline="always")
def _root(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]  # path halving
        i = parent[i]
    return i


@njit(cache=True, nogil=True)
def merge(parent, in_zone, members, count, hits, hit_count):
    """Joins the four particles of each of ``hits[:hit_count]`` into one zone.

    parent (N,): the union-find forest (parent[i] = i for a root); in_zone (N,) bool and
    members[:count]: the particles in some zone.  Returns the new member count.
    """
    for k in range(min(hit_count, hits.shape[0])):
        for i in range(4):
            q = hits[k, i]
            if not in_zone[q]:
                in_zone[q] = True
                members[count] = q
                count += 1
        r = _root(parent, hits[k, 0])
        for i in range(1, 4):
            s = _root(parent, hits[k, i])
            if s != r:
                parent[s] = r
    return count


@njit(inline="always")
def _solve3(m, b0, b1, b2):
    """x with m x = b for a symmetric 3x3 m (the zone's inertia); 0 where m is singular."""
    c00 = m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1]
    c01 = m[0, 2] * m[2, 1] - m[0, 1] * m[2, 2]
    c02 = m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]
    det = m[0, 0] * c00 + m[1, 0] * c01 + m[2, 0] * c02
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if not abs(det) > 1e-12 * trace * trace * trace:
        return 0.0, 0.0, 0.0  # collinear particles: the spin about their line is not defined
    c11 = m[0, 0] * m[2, 2] - m[0, 2] * m[2, 0]
    c12 = m[0, 2] * m[1, 0] - m[0, 0] * m[1, 2]
    c22 = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    return ((c00 * b0 + c01 * b1 + c02 * b2) / det, (c01 * b0 + c11 * b1 + c12 * b2) / det,
            (c02 * b0 + c12 * b1 + c22 * b2) / det)


@njit(cache=True, nogil=True)
def rigidify(x0, x, v, mass, pinned, parent, members, count, dt, rotate, sums):
    """Each zone of ``members[:count]`` moves rigidly over the step, in place on x and v.

    mass (N,) kg; pinned (N,) bool: a zone holding a pinned particle is held at rest;
    sums (N, 23) scratch: per root, mass, moment, momentum of u and of v, angular momenta
    of u and v, inertia (9), and a pinned flag.
    """
    for k in range(count):
        r = _root(parent, members[k])
        for j in range(sums.shape[1]):
            sums[r, j] = 0.0
    for k in range(count):
        i = members[k]
        r = _root(parent, i)
        m = mass[i]
        sums[r, 0] += m
        for d in range(3):
            sums[r, 1 + d] += m * x0[i, d]
            sums[r, 4 + d] += m * (x[i, d] - x0[i, d]) / dt
            sums[r, 7 + d] += m * v[i, d]
        if pinned[i]:
            sums[r, 22] = 1.0
    for k in range(count):
        i = members[k]
        r = _root(parent, i)
        if sums[r, 0] == 0.0:
            continue
        total = sums[r, 0]
        m = mass[i]
        r0 = x0[i, 0] - sums[r, 1] / total
        r1 = x0[i, 1] - sums[r, 2] / total
        r2 = x0[i, 2] - sums[r, 3] / total
        u0 = (x[i, 0] - x0[i, 0]) / dt
        u1 = (x[i, 1] - x0[i, 1]) / dt
        u2 = (x[i, 2] - x0[i, 2]) / dt
        sums[r, 10] += m * (r1 * u2 - r2 * u1)
        sums[r, 11] += m * (r2 * u0 - r0 * u2)
        sums[r, 12] += m * (r0 * u1 - r1 * u0)
        sums[r, 13] += m * (r1 * v[i, 2] - r2 * v[i, 1])
        sums[r, 14] += m * (r2 * v[i, 0] - r0 * v[i, 2])
        sums[r, 15] += m * (r0 * v[i, 1] - r1 * v[i, 0])
        rr = r0 * r0 + r1 * r1 + r2 * r2
        sums[r, 16] += m * (rr - r0 * r0)
        sums[r, 17] += m * (rr - r1 * r1)
        sums[r, 18] += m * (rr - r2 * r2)
        sums[r, 19] -= m * r0 * r1
        sums[r, 20] -= m * r0 * r2
        sums[r, 21] -= m * r1 * r2
    inertia = np.empty((3, 3))
    for k in range(count):
        i = members[k]
        r = _root(parent, i)
        total = sums[r, 0]
        if sums[r, 22] > 0.0 or total == 0.0:
            for d in range(3):
                x[i, d] = x0[i, d]
                v[i, d] = 0.0
            continue
        w0 = w1 = w2 = 0.0
        o0 = o1 = o2 = 0.0
        if rotate:
            inertia[0, 0] = sums[r, 16]
            inertia[1, 1] = sums[r, 17]
            inertia[2, 2] = sums[r, 18]
            inertia[0, 1] = inertia[1, 0] = sums[r, 19]
            inertia[0, 2] = inertia[2, 0] = sums[r, 20]
            inertia[1, 2] = inertia[2, 1] = sums[r, 21]
            w0, w1, w2 = _solve3(inertia, sums[r, 10], sums[r, 11], sums[r, 12])
            o0, o1, o2 = _solve3(inertia, sums[r, 13], sums[r, 14], sums[r, 15])
        r0 = x0[i, 0] - sums[r, 1] / total
        r1 = x0[i, 1] - sums[r, 2] / total
        r2 = x0[i, 2] - sums[r, 3] / total
        x[i, 0] = x0[i, 0] + dt * (sums[r, 4] / total + w1 * r2 - w2 * r1)
        x[i, 1] = x0[i, 1] + dt * (sums[r, 5] / total + w2 * r0 - w0 * r2)
        x[i, 2] = x0[i, 2] + dt * (sums[r, 6] / total + w0 * r1 - w1 * r0)
        v[i, 0] = sums[r, 7] / total + o1 * r2 - o2 * r1
        v[i, 1] = sums[r, 8] / total + o2 * r0 - o0 * r2
        v[i, 2] = sums[r, 9] / total + o0 * r1 - o1 * r0
