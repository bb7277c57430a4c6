"""Continuous collision detection for point-triangle and edge-edge pairs.

``accd_step`` bounds how far the Newton line search may move along a direction before any
boundary particle reaches a triangle of another body: additive CCD (Li, Kaufman, Jiang
2021, "Codimensional Incremental Potential Contact", Alg. 1).  It advances along the
segment by steps that provably cannot close the gap (the gap over the largest relative
displacement of the four points), so its answer is conservative, and it stops once the gap
has fallen to a fraction ``ACCD_GAP_FRACTION`` of its start: the iterate it allows keeps
a gap, however fast the approach.

``accd_edge_step`` does the same for pairs of edges (the distance between two segments),
so that no two edges cross either: between them the two keep every surface apart.

The candidate pairs come from the shared broad phase (``body_broadphase``).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .body_contact_terms import pair_vector
from .edge_edge_terms import edge_pair_vector

#: ACCD stops when the gap has fallen to this fraction of its start (the paper's s)
ACCD_GAP_FRACTION = 0.1
_ACCD_MAX_ITERATIONS = 100000


@njit(cache=True, nogil=True)
def _gap(x, d, t, p, a, b, c, buffer):
    for k, v in enumerate((p, a, b, c)):
        for e in range(3):
            buffer[k, e] = x[v, e] + t * d[v, e]
    r0, r1, r2, _wa, _wb, _wc = pair_vector(buffer, 0, 1, 2, 3)
    return np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)


@njit(cache=True, nogil=True)
def accd_step(x, d, points, triangles, tri, count, limit):
    """Largest t in [0, limit] such that no candidate pair meets on x -> x + t d (conservative).

    Returns limit where no pair can meet before it."""
    best = limit
    buffer = np.empty((4, 3))
    s = ACCD_GAP_FRACTION
    for i in range(count):
        p = points[i]
        tr = triangles[i]
        a, b, c = tri[tr, 0], tri[tr, 1], tri[tr, 2]
        # relative motion: remove the mean displacement of the four points
        m0 = 0.25 * (d[p, 0] + d[a, 0] + d[b, 0] + d[c, 0])
        m1 = 0.25 * (d[p, 1] + d[a, 1] + d[b, 1] + d[c, 1])
        m2 = 0.25 * (d[p, 2] + d[a, 2] + d[b, 2] + d[c, 2])
        lp = np.sqrt((d[p, 0] - m0) ** 2 + (d[p, 1] - m1) ** 2 + (d[p, 2] - m2) ** 2)
        lt = 0.0
        for v in (a, b, c):
            lt = max(lt, np.sqrt((d[v, 0] - m0) ** 2 + (d[v, 1] - m1) ** 2 + (d[v, 2] - m2) ** 2))
        lp += lt
        if lp == 0.0:
            continue
        gap = _gap(x, d, 0.0, p, a, b, c, buffer)
        if gap <= 0.0:
            return 0.0
        g = s * gap
        t = 0.0
        tl = (1.0 - s) * gap / lp
        for _ in range(_ACCD_MAX_ITERATIONS):
            if t + tl >= best:  # cannot lower the bound already found
                t = best
                break
            gap = _gap(x, d, t + tl, p, a, b, c, buffer)
            if gap < g:  # t (the last safe point) is this pair's time of impact
                break
            t += tl
            tl = 0.9 * gap / lp
        if t < best:
            best = t
    return best


@njit(cache=True, nogil=True)
def _edge_gap(x, d, t, a0, a1, b0, b1, buffer):
    for k, v in enumerate((a0, a1, b0, b1)):
        for e in range(3):
            buffer[k, e] = x[v, e] + t * d[v, e]
    r0, r1, r2, _s, _t = edge_pair_vector(buffer, 0, 1, 2, 3)
    return np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)


@njit(cache=True, nogil=True)
def accd_edge_step(x, d, first, second, edges, count, limit):
    """Largest t in [0, limit] such that no candidate edge pair (edges[first[i]],
    edges[second[i]]) meets on x -> x + t d (conservative, as ``accd_step``)."""
    best = limit
    buffer = np.empty((4, 3))
    s = ACCD_GAP_FRACTION
    for i in range(count):
        a0, a1 = edges[first[i], 0], edges[first[i], 1]
        b0, b1 = edges[second[i], 0], edges[second[i], 1]
        m0 = 0.25 * (d[a0, 0] + d[a1, 0] + d[b0, 0] + d[b1, 0])
        m1 = 0.25 * (d[a0, 1] + d[a1, 1] + d[b0, 1] + d[b1, 1])
        m2 = 0.25 * (d[a0, 2] + d[a1, 2] + d[b0, 2] + d[b1, 2])
        # the largest relative motion of a point of each edge bounds the gap's closing speed
        la = 0.0
        for v in (a0, a1):
            la = max(la, np.sqrt((d[v, 0] - m0) ** 2 + (d[v, 1] - m1) ** 2 + (d[v, 2] - m2) ** 2))
        lb = 0.0
        for v in (b0, b1):
            lb = max(lb, np.sqrt((d[v, 0] - m0) ** 2 + (d[v, 1] - m1) ** 2 + (d[v, 2] - m2) ** 2))
        lp = la + lb
        if lp == 0.0:
            continue
        gap = _edge_gap(x, d, 0.0, a0, a1, b0, b1, buffer)
        if gap <= 0.0:
            return 0.0
        g = s * gap
        t = 0.0
        tl = (1.0 - s) * gap / lp
        for _ in range(_ACCD_MAX_ITERATIONS):
            if t + tl >= best:
                t = best
                break
            gap = _edge_gap(x, d, t + tl, a0, a1, b0, b1, buffer)
            if gap < g:
                break
            t += tl
            tl = 0.9 * gap / lp
        if t < best:
            best = t
    return best
