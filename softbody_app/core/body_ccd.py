"""Continuous collision detection for point-triangle pairs, and a fallback broad phase.

``accd_step`` bounds how far the Newton line search may move along a direction before any
boundary particle reaches a triangle of another body: additive CCD (Li, Kaufman, Jiang
2021, "Codimensional Incremental Potential Contact", Alg. 1).  It advances along the
segment by steps that provably cannot close the gap (the gap over the largest relative
displacement of the four points), so its answer is conservative, and it stops once the gap
has fallen to a fraction ``ACCD_GAP_FRACTION`` of its start: the iterate it allows keeps
a gap, however fast the approach.

``candidate_pairs`` is the broad phase used where ``body_broadphase`` is not available:
per ordered pair of bodies, only the boundary particles and triangles whose swept,
padded boxes meet the intersection of the two bodies' boxes are tested against each
other (two stacked cubes: two thin slabs of the lattice, not all 950k pairs).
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


@njit(cache=True, nogil=True)
def _swept_boxes(x, x1, idx, pad, lo, hi):
    for j in range(idx.shape[0]):
        v = idx[j]
        for e in range(3):
            lo[j, e] = min(x[v, e], x1[v, e]) - pad
            hi[j, e] = max(x[v, e], x1[v, e]) + pad


@njit(cache=True, nogil=True)
def candidate_pairs(x, x1, pad, boundary, point_body, tri, tri_body, num_bodies, out_points, out_triangles):
    """(point, triangle) pairs of different bodies whose swept boxes (x -> x1, padded by
    ``pad`` m) overlap, written into out_points/out_triangles; returns their number (which
    may exceed the buffers' length: then only the first fit, and the caller grows them)."""
    nb = boundary.shape[0]
    nt = tri.shape[0]
    plo = np.empty((nb, 3))
    phi = np.empty((nb, 3))
    _swept_boxes(x, x1, boundary, pad, plo, phi)
    tlo = np.empty((nt, 3))
    thi = np.empty((nt, 3))
    for t in range(nt):
        for e in range(3):
            lo = np.inf
            hi = -np.inf
            for k in range(3):
                v = tri[t, k]
                lo = min(lo, x[v, e], x1[v, e])
                hi = max(hi, x[v, e], x1[v, e])
            tlo[t, e] = lo
            thi[t, e] = hi
    blo = np.full((num_bodies, 3), np.inf)
    bhi = np.full((num_bodies, 3), -np.inf)
    for j in range(nb):
        body = point_body[j]
        for e in range(3):
            blo[body, e] = min(blo[body, e], plo[j, e])
            bhi[body, e] = max(bhi[body, e], phi[j, e])
    count = 0
    sel_p = np.empty(nb, dtype=np.int64)
    sel_t = np.empty(nt, dtype=np.int64)
    for A in range(num_bodies):
        for B in range(num_bodies):
            if A == B:
                continue
            rlo = np.empty(3)
            rhi = np.empty(3)
            empty = False
            for e in range(3):
                rlo[e] = max(blo[A, e], blo[B, e])
                rhi[e] = min(bhi[A, e], bhi[B, e])
                if rlo[e] > rhi[e]:
                    empty = True
            if empty:
                continue
            np_ = 0
            for j in range(nb):
                if point_body[j] != A:
                    continue
                inside = True
                for e in range(3):
                    if plo[j, e] > rhi[e] or phi[j, e] < rlo[e]:
                        inside = False
                if inside:
                    sel_p[np_] = j
                    np_ += 1
            nt_ = 0
            for t in range(nt):
                if tri_body[t] != B:
                    continue
                inside = True
                for e in range(3):
                    if tlo[t, e] > rhi[e] or thi[t, e] < rlo[e]:
                        inside = False
                if inside:
                    sel_t[nt_] = t
                    nt_ += 1
            for jj in range(np_):
                j = sel_p[jj]
                for tt in range(nt_):
                    t = sel_t[tt]
                    overlap = True
                    for e in range(3):
                        if plo[j, e] > thi[t, e] or phi[j, e] < tlo[t, e]:
                            overlap = False
                            break
                    if overlap:
                        if count < out_points.shape[0]:
                            out_points[count] = boundary[j]
                            out_triangles[count] = t
                        count += 1
    return count
