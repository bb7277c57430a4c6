"""Swept (continuous) body contact of the explicit methods: time of impact and its impulse.

Over a step every particle moves on the straight line x(t) = x0 + t (x1 - x0), t in [0, 1].
A point p meets a triangle (a, b, c), or an edge (p1, p2) meets an edge (q1, q2), only
where the four points are coplanar: the triple product of three difference vectors, a
cubic in t (Provot 1997; Bridson, Fedkiw and Anderson 2002).  Its roots in [0, 1] are
bracketed between the roots of its derivative and bisected, so none is lost to a Newton
step; a root is a hit when the closest points of the two features are within the gap
``gap`` there and the relative motion along the contact normal is INTO the other body.

The normal of a point and a triangle is the triangle's outward normal, so a point that
started a little inside (within the contact tolerance) may always leave, and only an entry
is stopped.  Two edges have no inside of their own: their normal (the cross product) is
turned to the side the first edge started on, as in cloth (Bridson et al.; the responses
leave ``gap`` between them, so that side is known); where they started touching, to the
difference of the surfaces' normals at the edges (the sums of
their triangles' normals); and where those two surfaces face each other (opposed
normals) and say the first edge started inside the other body, it may leave.

One hit is a row: four particles with coefficients (1, -wa, -wb, -wc) for a point and a
triangle (w the barycentric weights of the closest point), (1 - s, s, -(1 - r), -r) for two
edges (s, r the parameters of their closest points), and a unit normal n.  The
coefficients sum to zero, so an impulse along a row keeps the total momentum.  The response
(``respond``):

* position: the end of the step is moved along n, shared by inverse mass, until the row's
  relative position is ``gap`` in front (the trajectory stopped at the impact): this is
  x1 = x0 + dt u with u the step's average velocity after the impulse;
* velocity: the relative normal velocity becomes at least the rebound of the approach
  at the start of the step (``contact_law.rebound_speed``; of the end velocity's approach
  where that is slower, so that no impulse adds kinetic energy), and Coulomb friction stops the relative
  sliding up to mu times that impulse (its dt-times displacement too: no creep).

The passes (``sweep``) test every candidate on the current end positions and respond at
once (Gauss-Seidel); ``record`` mode only lists the hits, for the impact zones.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .body_contact_terms import closest_weights
from .contact_law import coulomb_tangential, rebound_speed


@njit(inline="always")
def _cubic(c0, c1, c2, c3, t):
    return ((c3 * t + c2) * t + c1) * t + c0


@njit(cache=True, nogil=True)
def unit_interval_roots(c0, c1, c2, c3, roots):
    """The roots of c0 + c1 t + c2 t^2 + c3 t^3 in [0, 1], ascending, into ``roots`` (3,).

    The interval is split at the roots of the derivative, so the cubic is monotone on each
    piece and a sign change brackets exactly one root, found by bisection to machine
    precision.  Returns the number of roots.
    """
    if abs(c0) > abs(c1) + abs(c2) + abs(c3):
        return 0  # |f(t) - c0| <= |c1| + |c2| + |c3| on [0, 1]: no root (the common case)
    # the cubic lies in the hull of its Bernstein coefficients on [0, 1]: all of one sign,
    # by more than the rounding of the cubic's evaluation, and no bracket below can change sign
    margin = 1e-12 * (abs(c0) + abs(c1) + abs(c2) + abs(c3))
    b1 = c0 + c1 / 3.0
    b2 = c0 + (2.0 * c1 + c2) / 3.0
    b3 = c0 + c1 + c2 + c3
    if c0 > margin and b1 > margin and b2 > margin and b3 > margin:
        return 0
    if c0 < -margin and b1 < -margin and b2 < -margin and b3 < -margin:
        return 0
    breaks = np.empty(4)
    breaks[0] = 0.0
    count = 1
    # 3 c3 t^2 + 2 c2 t + c1 = 0
    qa = 3.0 * c3
    qb = 2.0 * c2
    qc = c1
    if qa != 0.0:
        disc = qb * qb - 4.0 * qa * qc
        if disc > 0.0:
            sq = math.sqrt(disc)
            # the stable form of the two roots
            q = -0.5 * (qb + math.copysign(sq, qb))
            r1 = q / qa
            r2 = qc / q if q != 0.0 else r1
            lo = min(r1, r2)
            hi = max(r1, r2)
            if 0.0 < lo < 1.0:
                breaks[count] = lo
                count += 1
            if 0.0 < hi < 1.0 and hi != lo:
                breaks[count] = hi
                count += 1
    elif qb != 0.0:
        r = -qc / qb
        if 0.0 < r < 1.0:
            breaks[count] = r
            count += 1
    breaks[count] = 1.0
    count += 1
    found = 0
    for k in range(count - 1):
        lo = breaks[k]
        hi = breaks[k + 1]
        flo = _cubic(c0, c1, c2, c3, lo)
        fhi = _cubic(c0, c1, c2, c3, hi)
        if flo == 0.0:
            if found == 0 or roots[found - 1] != lo:
                roots[found] = lo
                found += 1
            continue
        if fhi == 0.0:
            if k == count - 2:
                roots[found] = hi
                found += 1
            continue
        if (flo < 0.0) == (fhi < 0.0):
            continue
        for _ in range(64):
            mid = 0.5 * (lo + hi)
            if mid <= lo or mid >= hi:
                break
            fm = _cubic(c0, c1, c2, c3, mid)
            if (fm < 0.0) == (flo < 0.0):
                lo = mid
                flo = fm
            else:
                hi = mid
        roots[found] = 0.5 * (lo + hi)
        found += 1
    return found


@njit(inline="always")
def _coplanarity(x0, x1, o, i, j, k):
    """Coefficients of ((x_i - x_o) x (x_j - x_o)) . (x_k - x_o) along the step, a cubic in t."""
    e0 = x0[i, 0] - x0[o, 0]
    e1 = x0[i, 1] - x0[o, 1]
    e2 = x0[i, 2] - x0[o, 2]
    f0 = x0[j, 0] - x0[o, 0]
    f1 = x0[j, 1] - x0[o, 1]
    f2 = x0[j, 2] - x0[o, 2]
    g0 = x0[k, 0] - x0[o, 0]
    g1 = x0[k, 1] - x0[o, 1]
    g2 = x0[k, 2] - x0[o, 2]
    de0 = (x1[i, 0] - x1[o, 0]) - e0
    de1 = (x1[i, 1] - x1[o, 1]) - e1
    de2 = (x1[i, 2] - x1[o, 2]) - e2
    df0 = (x1[j, 0] - x1[o, 0]) - f0
    df1 = (x1[j, 1] - x1[o, 1]) - f1
    df2 = (x1[j, 2] - x1[o, 2]) - f2
    dg0 = (x1[k, 0] - x1[o, 0]) - g0
    dg1 = (x1[k, 1] - x1[o, 1]) - g1
    dg2 = (x1[k, 2] - x1[o, 2]) - g2
    # e x f, and its parts linear and quadratic in t
    a0 = e1 * f2 - e2 * f1
    a1 = e2 * f0 - e0 * f2
    a2 = e0 * f1 - e1 * f0
    b0 = (de1 * f2 - de2 * f1) + (e1 * df2 - e2 * df1)
    b1 = (de2 * f0 - de0 * f2) + (e2 * df0 - e0 * df2)
    b2 = (de0 * f1 - de1 * f0) + (e0 * df1 - e1 * df0)
    q0 = de1 * df2 - de2 * df1
    q1 = de2 * df0 - de0 * df2
    q2 = de0 * df1 - de1 * df0
    c0 = a0 * g0 + a1 * g1 + a2 * g2
    c1 = b0 * g0 + b1 * g1 + b2 * g2 + a0 * dg0 + a1 * dg1 + a2 * dg2
    c2 = q0 * g0 + q1 * g1 + q2 * g2 + b0 * dg0 + b1 * dg1 + b2 * dg2
    c3 = q0 * dg0 + q1 * dg1 + q2 * dg2
    return c0, c1, c2, c3


@njit(inline="always")
def _at(x0, x1, t, q, out, row):
    for d in range(3):
        out[row, d] = x0[q, d] + t * (x1[q, d] - x0[q, d])


@njit(inline="always")
def _triangle_normal(y, a, b, c):
    """The (unnormalised, area-weighted) normal of triangle abc of positions y."""
    e0 = y[b, 0] - y[a, 0]
    e1 = y[b, 1] - y[a, 1]
    e2 = y[b, 2] - y[a, 2]
    f0 = y[c, 0] - y[a, 0]
    f1 = y[c, 1] - y[a, 1]
    f2 = y[c, 2] - y[a, 2]
    return e1 * f2 - e2 * f1, e2 * f0 - e0 * f2, e0 * f1 - e1 * f0


@njit(cache=True, nogil=True)
def point_triangle_impact(x0, x1, p, a, b, c, gap, roots, buf):
    """The first entry of point p into triangle abc (outward normal) over x0 -> x1.

    Returns (t, n0, n1, n2, wa, wb, wc) with t in [0, 1], n the triangle's unit outward
    normal at t and w the weights of p's closest point on it; t = -1 if there is none.
    ``roots`` (3,) and ``buf`` (4, 3) are scratch.
    """
    c0, c1, c2, c3 = _coplanarity(x0, x1, a, b, c, p)
    found = unit_interval_roots(c0, c1, c2, c3, roots)
    for k in range(found):
        t = roots[k]
        _at(x0, x1, t, p, buf, 0)
        _at(x0, x1, t, a, buf, 1)
        _at(x0, x1, t, b, buf, 2)
        _at(x0, x1, t, c, buf, 3)
        wa, wb, wc = closest_weights(buf[0, 0], buf[0, 1], buf[0, 2], buf[1, 0], buf[1, 1],
                                     buf[1, 2], buf[2, 0], buf[2, 1], buf[2, 2], buf[3, 0],
                                     buf[3, 1], buf[3, 2])
        r0 = buf[0, 0] - wa * buf[1, 0] - wb * buf[2, 0] - wc * buf[3, 0]
        r1 = buf[0, 1] - wa * buf[1, 1] - wb * buf[2, 1] - wc * buf[3, 1]
        r2 = buf[0, 2] - wa * buf[1, 2] - wb * buf[2, 2] - wc * buf[3, 2]
        if r0 * r0 + r1 * r1 + r2 * r2 > gap * gap:
            continue  # coplanar, but beside the triangle
        n0, n1, n2 = _triangle_normal(buf, 1, 2, 3)
        size = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if size == 0.0:
            continue  # a degenerate triangle: its neighbours take the hit
        n0 /= size
        n1 /= size
        n2 /= size
        # the relative displacement over the step along n: < 0 enters the body
        u = 0.0
        for d in range(3):
            nd = n0 if d == 0 else (n1 if d == 1 else n2)
            u += nd * ((x1[p, d] - x0[p, d]) - wa * (x1[a, d] - x0[a, d])
                       - wb * (x1[b, d] - x0[b, d]) - wc * (x1[c, d] - x0[c, d]))
        if u < 0.0:
            return t, n0, n1, n2, wa, wb, wc
    return -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0


@njit(inline="always")
def segment_closest(buf):
    """Parameters (s, r) of the closest points of segments buf[0]-buf[1] and buf[2]-buf[3]
    (Ericson, Real-Time Collision Detection, 5.1.9), each clamped to [0, 1]."""
    d10 = buf[1, 0] - buf[0, 0]
    d11 = buf[1, 1] - buf[0, 1]
    d12 = buf[1, 2] - buf[0, 2]
    d20 = buf[3, 0] - buf[2, 0]
    d21 = buf[3, 1] - buf[2, 1]
    d22 = buf[3, 2] - buf[2, 2]
    r0 = buf[0, 0] - buf[2, 0]
    r1 = buf[0, 1] - buf[2, 1]
    r2 = buf[0, 2] - buf[2, 2]
    a = d10 * d10 + d11 * d11 + d12 * d12
    e = d20 * d20 + d21 * d21 + d22 * d22
    f = d20 * r0 + d21 * r1 + d22 * r2
    if a <= 0.0 and e <= 0.0:
        return 0.0, 0.0
    if a <= 0.0:
        return 0.0, min(max(f / e, 0.0), 1.0)
    c = d10 * r0 + d11 * r1 + d12 * r2
    if e <= 0.0:
        return min(max(-c / a, 0.0), 1.0), 0.0
    b = d10 * d20 + d11 * d21 + d12 * d22
    denominator = a * e - b * b
    s = min(max((b * f - c * e) / denominator, 0.0), 1.0) if denominator > 0.0 else 0.0
    r = (b * s + f) / e
    if r < 0.0:
        r = 0.0
        s = min(max(-c / a, 0.0), 1.0)
    elif r > 1.0:
        r = 1.0
        s = min(max((b - c) / a, 0.0), 1.0)
    return s, r


@njit(cache=True, nogil=True)
def edge_edge_impact(x0, x1, p1, p2, q1, q2, sides, gap, roots, buf):
    """The first entry of edge p1p2 into the body of edge q1q2 over x0 -> x1.

    ``sides`` (4, 3): the vertices of the triangles at each edge (p's two, then q's two; a
    row of -1 for none), whose normals orient the contact normal.
    Returns (t, n0, n1, n2, s, r), n pointing out of q's body towards p's, s and r the
    closest points' parameters; t = -1 if there is none.  ``roots`` (3,), ``buf`` (4, 3).
    """
    c0, c1, c2, c3 = _coplanarity(x0, x1, p1, p2, q1, q2)
    found = unit_interval_roots(c0, c1, c2, c3, roots)
    for k in range(found):
        t = roots[k]
        _at(x0, x1, t, p1, buf, 0)
        _at(x0, x1, t, p2, buf, 1)
        _at(x0, x1, t, q1, buf, 2)
        _at(x0, x1, t, q2, buf, 3)
        s, r = segment_closest(buf)
        g0 = (buf[0, 0] + s * (buf[1, 0] - buf[0, 0])) - (buf[2, 0] + r * (buf[3, 0] - buf[2, 0]))
        g1 = (buf[0, 1] + s * (buf[1, 1] - buf[0, 1])) - (buf[2, 1] + r * (buf[3, 1] - buf[2, 1]))
        g2 = (buf[0, 2] + s * (buf[1, 2] - buf[0, 2])) - (buf[2, 2] + r * (buf[3, 2] - buf[2, 2]))
        if g0 * g0 + g1 * g1 + g2 * g2 > gap * gap:
            continue
        if s <= 0.0 or s >= 1.0 or r <= 0.0 or r >= 1.0:
            continue  # an end of an edge: a point-triangle contact of a neighbour takes it
        e0 = buf[1, 0] - buf[0, 0]
        e1 = buf[1, 1] - buf[0, 1]
        e2 = buf[1, 2] - buf[0, 2]
        f0 = buf[3, 0] - buf[2, 0]
        f1 = buf[3, 1] - buf[2, 1]
        f2 = buf[3, 2] - buf[2, 2]
        n0 = e1 * f2 - e2 * f1
        n1 = e2 * f0 - e0 * f2
        n2 = e0 * f1 - e1 * f0
        size = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if not size > 1e-9 * math.sqrt((e0 * e0 + e1 * e1 + e2 * e2) * (f0 * f0 + f1 * f1 + f2 * f2)):
            continue  # (nearly) parallel: the end points' point-triangle tests cover it
        n0 /= size
        n1 /= size
        n2 /= size
        # the surfaces' normals at each edge (the sums of their triangles' unit normals)
        pa0 = pa1 = pa2 = 0.0
        qa0 = qa1 = qa2 = 0.0
        for side in range(4):
            if sides[side, 0] < 0:
                continue
            for corner in range(3):
                _at(x0, x1, t, sides[side, corner], buf, corner)
            a0, a1, a2 = _triangle_normal(buf, 0, 1, 2)
            size = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
            if not size > 0.0:
                continue
            if side < 2:
                pa0 += a0 / size
                pa1 += a1 / size
                pa2 += a2 / size
            else:
                qa0 += a0 / size
                qa1 += a1 / size
                qa2 += a2 / size
        # n out of q's side towards p's: the side p's edge started on, as in cloth
        start = 0.0
        for d in range(3):
            nd = n0 if d == 0 else (n1 if d == 1 else n2)
            start += nd * ((1.0 - s) * x0[p1, d] + s * x0[p2, d]
                           - (1.0 - r) * x0[q1, d] - r * x0[q2, d])
        along = n0 * (qa0 - pa0) + n1 * (qa1 - pa1) + n2 * (qa2 - pa2)
        if abs(start) <= 1e-3 * gap:
            start = along  # touching at the start: the surfaces' orientation decides
        if start < 0.0:
            n0 = -n0
            n1 = -n1
            n2 = -n2
            along = -along
        # two surfaces that face each other (opposed normals) tell inside from outside:
        # an edge that started inside the other body may leave
        pq = pa0 * qa0 + pa1 * qa1 + pa2 * qa2
        pp = math.sqrt(pa0 * pa0 + pa1 * pa1 + pa2 * pa2)
        qq = math.sqrt(qa0 * qa0 + qa1 * qa1 + qa2 * qa2)
        if pq < -0.5 * pp * qq and along < 0.0:
            continue
        u = 0.0
        for d in range(3):
            nd = n0 if d == 0 else (n1 if d == 1 else n2)
            u += nd * ((1.0 - s) * (x1[p1, d] - x0[p1, d]) + s * (x1[p2, d] - x0[p2, d])
                       - (1.0 - r) * (x1[q1, d] - x0[q1, d]) - r * (x1[q2, d] - x0[q2, d]))
        if u < 0.0:
            return t, n0, n1, n2, s, r
    return -1.0, 0.0, 0.0, 0.0, 0.0, 0.0


@njit(inline="always")
def _row_dot(y, ids, coef, n0, n1, n2):
    total = 0.0
    for i in range(4):
        q = ids[i]
        total += coef[i] * (y[q, 0] * n0 + y[q, 1] * n1 + y[q, 2] * n2)
    return total


@njit(inline="always")
def _row_apply(y, ids, coef, inv_mass, g0, g1, g2):
    for i in range(4):
        q = ids[i]
        f = inv_mass[q] * coef[i]
        y[q, 0] += f * g0
        y[q, 1] += f * g1
        y[q, 2] += f * g2


@njit(cache=True, nogil=True)
def respond(v0, x, v, inv_mass, ids, coef, n0, n1, n2, restitution, mu, threshold, dt, gap):
    """The impulse of one hit row, in place on the end positions ``x`` and velocities ``v``.

    Returns the normal velocity impulse per unit mass weight (m/s times kg).
    """
    w = 0.0
    for i in range(4):
        w += coef[i] * coef[i] * inv_mass[ids[i]]
    if w == 0.0:
        return 0.0  # every particle of it pinned
    # the trajectory stops at the impact, ``gap`` in front
    lift = max(gap - _row_dot(x, ids, coef, n0, n1, n2), 0.0) / w
    _row_apply(x, ids, coef, inv_mass, lift * n0, lift * n1, lift * n2)
    # the approach at the start of the step, but never faster than the row's own now: an
    # impulse from vn to a rebound above |vn| would add kinetic energy
    vn = _row_dot(v, ids, coef, n0, n1, n2)
    approach = min(max(-_row_dot(v0, ids, coef, n0, n1, n2), 0.0), max(-vn, 0.0))
    target = rebound_speed(approach, restitution, threshold)
    normal = max(target - vn, 0.0) / w
    _row_apply(v, ids, coef, inv_mass, normal * n0, normal * n1, normal * n2)
    if normal > 0.0 and mu > 0.0:
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for i in range(4):
            q = ids[i]
            s0 += coef[i] * v[q, 0]
            s1 += coef[i] * v[q, 1]
            s2 += coef[i] * v[q, 2]
        vn = s0 * n0 + s1 * n1 + s2 * n2
        s0 -= vn * n0
        s1 -= vn * n1
        s2 -= vn * n2
        slip = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
        if slip > 0.0:
            # the impulse slip / w stops the sliding; the cone allows mu * normal of it
            scale = coulomb_tangential(slip / w, normal, mu) / w
            _row_apply(v, ids, coef, inv_mass, -scale * s0, -scale * s1, -scale * s2)
            # the same change of the step's average velocity: no creep
            _row_apply(x, ids, coef, inv_mass, -dt * scale * s0, -dt * scale * s1,
                       -dt * scale * s2)
    return normal


@njit(inline="always")
def _apart(y0, y1, i, j, k, l, first, margin):
    """Whether the swept boxes over y0 -> y1 of particles i..l's first ``first`` and the rest
    are more than ``margin`` apart along some axis: then no two points of the two features
    come within ``margin`` of each other during the step (each moves inside its box)."""
    for d in range(3):
        p0 = y0[i, d]
        p1 = y1[i, d]
        lo_a = min(p0, p1)
        hi_a = max(p0, p1)
        if first == 2:
            lo_a = min(lo_a, y0[j, d], y1[j, d])
            hi_a = max(hi_a, y0[j, d], y1[j, d])
            lo_b = min(y0[k, d], y1[k, d], y0[l, d], y1[l, d])
            hi_b = max(y0[k, d], y1[k, d], y0[l, d], y1[l, d])
        else:
            lo_b = min(y0[j, d], y1[j, d], y0[k, d], y1[k, d], y0[l, d], y1[l, d])
            hi_b = max(y0[j, d], y1[j, d], y0[k, d], y1[k, d], y0[l, d], y1[l, d])
        if lo_a > hi_b + margin or lo_b > hi_a + margin:
            return True
    return False


@njit(cache=True, nogil=True)
def sweep(x0, v0, x, v, inv_mass, pair_points, pair_triangles, triangles, edge_first,
          edge_second, edges, edge_sides, restitution, mu, threshold, dt, gap, record, hits,
          changed, serial, since):
    """One pass over the candidates on x0 -> x: each entry found is answered at once.

    pair_points, pair_triangles: the (point, triangle) candidates; edge_first, edge_second:
    the (edge, edge) candidates (rows of ``edges``, (E, 2)); edge_sides (E, 2): the
    triangles at each edge (-1 for none).  With ``record`` the hits are only listed, their
    four particles in ``hits`` (H, 4), up to its length.  Returns the number of hits.

    changed (N,) int64: the serial of the pass that last moved each particle; this pass,
    ``serial``, writes it for the particles it answers.  A pair none of whose particles
    (with the triangles at two edges, which orient their normal) has changed since the pass
    ``since`` (since < 0: test every pair) is skipped: it was tested on these very end
    positions and found no hit, and the test depends on nothing else.
    """
    roots = np.empty(3)
    buf = np.empty((4, 3))
    sides = np.empty((4, 3), dtype=np.int64)
    ids = np.empty(4, dtype=np.int64)
    coef = np.empty(4)
    # a hit needs the features within ``gap`` at some time of the step; twice that covers
    # the rounding of the positions along the step, so the filter never drops a hit
    margin = 2.0 * gap
    count = 0
    for k in range(pair_points.shape[0]):
        p = pair_points[k]
        tr = pair_triangles[k]
        a = triangles[tr, 0]
        b = triangles[tr, 1]
        c = triangles[tr, 2]
        if p == a or p == b or p == c:
            continue
        if since >= 0 and (changed[p] < since and changed[a] < since and changed[b] < since
                           and changed[c] < since):
            continue
        if _apart(x0, x, p, a, b, c, 1, margin):
            continue
        c0, c1, c2, c3 = _coplanarity(x0, x, a, b, c, p)
        if unit_interval_roots(c0, c1, c2, c3, roots) == 0:
            continue
        t, n0, n1, n2, wa, wb, wc = point_triangle_impact(x0, x, p, a, b, c, gap, roots, buf)
        if t < 0.0:
            continue
        ids[0] = p
        ids[1] = a
        ids[2] = b
        ids[3] = c
        if record:
            if count < hits.shape[0]:
                hits[count, :] = ids
        else:
            coef[0] = 1.0
            coef[1] = -wa
            coef[2] = -wb
            coef[3] = -wc
            respond(v0, x, v, inv_mass, ids, coef, n0, n1, n2, restitution, mu, threshold, dt,
                    gap)
            for i in range(4):
                changed[ids[i]] = serial
        count += 1
    for k in range(edge_first.shape[0]):
        e = edge_first[k]
        f = edge_second[k]
        p1 = edges[e, 0]
        p2 = edges[e, 1]
        q1 = edges[f, 0]
        q2 = edges[f, 1]
        if p1 == q1 or p1 == q2 or p2 == q1 or p2 == q2:
            continue
        if since >= 0 and (changed[p1] < since and changed[p2] < since and changed[q1] < since
                           and changed[q2] < since):
            # the ends unmoved: a moved vertex of the triangles at the edges still counts
            moved = False
            for side in range(4):
                tr = edge_sides[e if side < 2 else f, side % 2]
                if tr >= 0:
                    for corner in range(3):
                        moved = moved or changed[triangles[tr, corner]] >= since
            if not moved:
                continue
        if _apart(x0, x, p1, p2, q1, q2, 2, margin):
            continue
        # no coplanar moment, no hit: the test below starts with the same cubic
        c0, c1, c2, c3 = _coplanarity(x0, x, p1, p2, q1, q2)
        if unit_interval_roots(c0, c1, c2, c3, roots) == 0:
            continue
        for side in range(4):
            g = e if side < 2 else f
            tr = edge_sides[g, side % 2]
            for corner in range(3):
                sides[side, corner] = triangles[tr, corner] if tr >= 0 else -1
        t, n0, n1, n2, s, r = edge_edge_impact(x0, x, p1, p2, q1, q2, sides, gap, roots, buf)
        if t < 0.0:
            continue
        ids[0] = p1
        ids[1] = p2
        ids[2] = q1
        ids[3] = q2
        if record:
            if count < hits.shape[0]:
                hits[count, :] = ids
        else:
            coef[0] = 1.0 - s
            coef[1] = s
            coef[2] = -(1.0 - r)
            coef[3] = -r
            respond(v0, x, v, inv_mass, ids, coef, n0, n1, n2, restitution, mu, threshold, dt,
                    gap)
            for i in range(4):
                changed[ids[i]] = serial
        count += 1
    return count


@njit(cache=True, nogil=True)
def energy_change(x_before, v_before, x, v, mass, gravity, ends, rest_length, stiffness,
                  changed):
    """The change (J) of kinetic + spring + gravitational energy from (x_before, v_before)
    to (x, v), summed over the particles that changed and the springs at them only.

    changed (N,) bool is scratch; it is left marking the particles that changed.
    """
    total = 0.0
    for i in range(x.shape[0]):
        changed[i] = (x[i, 0] != x_before[i, 0] or x[i, 1] != x_before[i, 1]
                      or x[i, 2] != x_before[i, 2] or v[i, 0] != v_before[i, 0]
                      or v[i, 1] != v_before[i, 1] or v[i, 2] != v_before[i, 2])
        if not changed[i]:
            continue
        for d in range(3):
            total += 0.5 * mass[i] * (v[i, d] * v[i, d] - v_before[i, d] * v_before[i, d])
            total -= mass[i] * (x[i, d] - x_before[i, d]) * gravity[d]
    for k in range(ends.shape[0]):
        a = ends[k, 0]
        b = ends[k, 1]
        if not (changed[a] or changed[b]):
            continue
        after = math.sqrt((x[a, 0] - x[b, 0]) ** 2 + (x[a, 1] - x[b, 1]) ** 2
                          + (x[a, 2] - x[b, 2]) ** 2) - rest_length[k]
        before = math.sqrt((x_before[a, 0] - x_before[b, 0]) ** 2
                           + (x_before[a, 1] - x_before[b, 1]) ** 2
                           + (x_before[a, 2] - x_before[b, 2]) ** 2) - rest_length[k]
        total += 0.5 * stiffness[k] * (after * after - before * before)
    return total


@njit(cache=True, nogil=True)
def take_out_kinetic_energy(v, mass, chosen, excess):
    """Removes up to ``excess`` J of kinetic energy from the particles ``chosen`` (N,) bool.

    Their velocities about their mass-weighted mean are scaled down, so their momentum is
    kept; where they have less relative kinetic energy than that, all of it goes.  Returns
    the energy removed (J).
    """
    total = 0.0
    p0 = p1 = p2 = 0.0
    for i in range(v.shape[0]):
        if chosen[i]:
            total += mass[i]
            p0 += mass[i] * v[i, 0]
            p1 += mass[i] * v[i, 1]
            p2 += mass[i] * v[i, 2]
    if total == 0.0:
        return 0.0
    p0 /= total
    p1 /= total
    p2 /= total
    relative = 0.0
    for i in range(v.shape[0]):
        if chosen[i]:
            relative += 0.5 * mass[i] * ((v[i, 0] - p0) ** 2 + (v[i, 1] - p1) ** 2
                                         + (v[i, 2] - p2) ** 2)
    if not relative > 0.0:
        return 0.0
    scale = math.sqrt(max(1.0 - excess / relative, 0.0))
    for i in range(v.shape[0]):
        if chosen[i]:
            v[i, 0] = p0 + scale * (v[i, 0] - p0)
            v[i, 1] = p1 + scale * (v[i, 1] - p1)
            v[i, 2] = p2 + scale * (v[i, 2] - p2)
    return (1.0 - scale * scale) * relative


@njit(cache=True, nogil=True)
def largest_move(x, y):
    """The largest |x - y| of any coordinate (m): how far any particle has moved."""
    largest = 0.0
    for i in range(x.shape[0]):
        for d in range(3):
            largest = max(largest, abs(x[i, d] - y[i, d]))
    return largest


def edge_sides(triangles: np.ndarray, edges: np.ndarray, num_particles: int) -> np.ndarray:
    """(E, 2) int64: the (up to two) triangles at each edge of ``edges`` ((E, 2), each sorted
    low, high), -1 where none."""
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    sides = np.full((edges.shape[0], 2), -1, dtype=np.int64)
    if edges.shape[0] == 0 or triangles.shape[0] == 0:
        return sides
    ends = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    ends.sort(axis=1)
    owner = np.tile(np.arange(triangles.shape[0]), 3)
    key = ends[:, 0] * num_particles + ends[:, 1]
    edge_key = edges[:, 0] * num_particles + edges[:, 1]
    order = np.argsort(edge_key)
    found = np.searchsorted(edge_key[order], key)
    found = np.minimum(found, len(order) - 1)
    known = edge_key[order][found] == key
    edge = order[found[known]]
    owner = owner[known]
    by_edge = np.argsort(edge, kind="stable")
    edge, owner = edge[by_edge], owner[by_edge]
    # rank of each triangle among its edge's
    first = np.searchsorted(edge, edge)
    rank = np.arange(len(edge)) - first
    keep = rank < 2
    sides[edge[keep], rank[keep]] = owner[keep]
    return sides
