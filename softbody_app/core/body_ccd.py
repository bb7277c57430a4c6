"""Continuous collision detection for point-triangle pairs.

``accd_step`` bounds how far the Newton line search may move along a direction before any
boundary particle reaches a triangle of another body: additive CCD (Li, Kaufman, Jiang
2021, "Codimensional Incremental Potential Contact", Alg. 1).  It advances along the
segment by steps that provably cannot close the gap (the gap over the largest relative
displacement of the four points), so its answer is conservative, and it stops once the gap
has fallen to a fraction ``ACCD_GAP_FRACTION`` of its start: the iterate it allows keeps
a gap, however fast the approach.

The candidate pairs come from the shared broad phase (``body_broadphase``).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .body_contact_terms import pair_vector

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
