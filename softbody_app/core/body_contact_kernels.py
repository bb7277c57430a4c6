"""Compiled loops of the explicit methods' body-on-body contact (``body_contact``).

One pair is a boundary particle p and a surface triangle (a, b, c) of another body, with
outward unit normal n (counter-clockwise seen from outside) at the END of the step.  The
loops never allocate: the caller passes the candidates (``body_broadphase``) and a flag
buffer, both per model.
"""
from __future__ import annotations

import math

from numba import njit

#: m: a point this close behind a plane at the start of the step counts as having crossed
#: it during the step (round-off of the last step's projection onto it), as
#: ``contact.TOUCH_DISTANCE``
CROSSING_SLACK = 1e-9


@njit(inline="always")
def _plane(x, p, a, b, c):
    """(n, distance of p to the triangle's plane, barycentric weights of its projection,
    distance of the projection outside the triangle: <= 0 inside)."""
    e0 = x[b, 0] - x[a, 0]
    e1 = x[b, 1] - x[a, 1]
    e2 = x[b, 2] - x[a, 2]
    f0 = x[c, 0] - x[a, 0]
    f1 = x[c, 1] - x[a, 1]
    f2 = x[c, 2] - x[a, 2]
    n0 = e1 * f2 - e2 * f1
    n1 = e2 * f0 - e0 * f2
    n2 = e0 * f1 - e1 * f0
    area2 = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    if area2 == 0.0:
        return 0.0, 0.0, 0.0, math.inf, -1.0, -1.0, -1.0, math.inf  # degenerate: never a contact
    n0 /= area2
    n1 /= area2
    n2 /= area2
    g0 = x[p, 0] - x[a, 0]
    g1 = x[p, 1] - x[a, 1]
    g2 = x[p, 2] - x[a, 2]
    distance = g0 * n0 + g1 * n1 + g2 * n2
    # barycentric weights of the projection (the normal part of g drops out of the dots)
    d00 = e0 * e0 + e1 * e1 + e2 * e2
    d01 = e0 * f0 + e1 * f1 + e2 * f2
    d11 = f0 * f0 + f1 * f1 + f2 * f2
    d20 = g0 * e0 + g1 * e1 + g2 * e2
    d21 = g0 * f0 + g1 * f1 + g2 * f2
    denominator = d00 * d11 - d01 * d01
    wb = (d11 * d20 - d01 * d21) / denominator
    wc = (d00 * d21 - d01 * d20) / denominator
    wa = 1.0 - wb - wc
    # how far (m) the projection lies outside the triangle: weight w_i below zero is
    # -w_i times the altitude from vertex i beyond the opposite edge
    h0 = x[c, 0] - x[b, 0]
    h1 = x[c, 1] - x[b, 1]
    h2 = x[c, 2] - x[b, 2]
    outside = max(-wa * area2 / math.sqrt(h0 * h0 + h1 * h1 + h2 * h2),
                  -wb * area2 / math.sqrt(f0 * f0 + f1 * f1 + f2 * f2),
                  -wc * area2 / math.sqrt(d00))
    return n0, n1, n2, distance, wa, wb, wc, outside


@njit(cache=True, nogil=True)
def vertex_normals(x, triangles, normals):
    """normals[i] = the sum of the (area-weighted) normals of the triangles at vertex i.

    Only the rows of triangle vertices are written; not normalised (only signs are used).
    """
    for t in range(triangles.shape[0]):
        for corner in range(3):
            i = triangles[t, corner]
            normals[i, 0] = 0.0
            normals[i, 1] = 0.0
            normals[i, 2] = 0.0
    for t in range(triangles.shape[0]):
        a = triangles[t, 0]
        b = triangles[t, 1]
        c = triangles[t, 2]
        e0 = x[b, 0] - x[a, 0]
        e1 = x[b, 1] - x[a, 1]
        e2 = x[b, 2] - x[a, 2]
        f0 = x[c, 0] - x[a, 0]
        f1 = x[c, 1] - x[a, 1]
        f2 = x[c, 2] - x[a, 2]
        n0 = e1 * f2 - e2 * f1
        n1 = e2 * f0 - e0 * f2
        n2 = e0 * f1 - e1 * f0
        for corner in range(3):
            i = triangles[t, corner]
            normals[i, 0] += n0
            normals[i, 1] += n1
            normals[i, 2] += n2


@njit(inline="always")
def _rank(x0, x, p, triangles, t, tolerance, normals):
    """(qualifies, crossed, end distance) of the pair of point p and triangle t."""
    a = triangles[t, 0]
    b = triangles[t, 1]
    c = triangles[t, 2]
    end = _plane(x, p, a, b, c)
    distance = end[3]
    if not (distance < 0.0 and end[7] <= tolerance):
        return False, False, distance
    if end[0] * normals[p, 0] + end[1] * normals[p, 1] + end[2] * normals[p, 2] > 0.0:
        # the point's own surface faces the same way as the triangle: two side faces side by
        # side (a corner of a stack), never a contact
        return False, False, distance
    start = _plane(x0, p, a, b, c)[3]
    if not start >= -tolerance:
        return False, False, distance  # started inside: a face of the far side
    return True, start >= -CROSSING_SLACK, distance


@njit(cache=True, nogil=True)
def _select(x0, x, pair_points, pair_triangles, triangles, triangle_body, active, tolerance,
            normals):
    """active[k] = 1 for the pair that resolves its point against its triangle's body, else 0.

    The pairs of one point are consecutive (``body_broadphase``).  A pair qualifies when
    the point ends the step behind the triangle's plane, its projection within
    ``tolerance`` of the triangle, the point's own surface facing the triangle (its vertex
    normal, from ``normals``, against the triangle's), and started the step outside it or at
    most ``tolerance`` inside.  Of the qualifying pairs of a point and one body, the one it crossed during the
    step (outside at the start, up to round-off) wins, then the shallowest at the end: the
    face it came through, not a neighbouring face it sits slightly behind (a side face at a
    cube's corner).  Returns the number of contacts.
    """
    count = pair_points.shape[0]
    contacts = 0
    first = 0
    while first < count:
        last = first
        while last < count and pair_points[last] == pair_points[first]:
            last += 1
        p = pair_points[first]
        for k in range(first, last):
            active[k] = 0
            ok, crossed, depth = _rank(x0, x, p, triangles, pair_triangles[k], tolerance,
                                      normals)
            if not ok:
                continue
            body = triangle_body[pair_triangles[k]]
            best = True
            for j in range(first, last):
                if j == k or triangle_body[pair_triangles[j]] != body:
                    continue
                ok_j, crossed_j, depth_j = _rank(x0, x, p, triangles, pair_triangles[j],
                                                tolerance, normals)
                if not ok_j:
                    continue
                if (crossed_j and not crossed) or (crossed_j == crossed and (
                        depth_j > depth or (depth_j == depth and j < k))):
                    best = False
                    break
            if best:
                active[k] = 1
                contacts += 1
        first = last
    return contacts


@njit(inline="always")
def _opposed(x, triangles, s, t):
    """Whether triangles s and t face each other (their normals at more than 90 degrees)."""
    m = _plane(x, triangles[s, 0], triangles[s, 0], triangles[s, 1], triangles[s, 2])
    n = _plane(x, triangles[t, 0], triangles[t, 0], triangles[t, 1], triangles[t, 2])
    return m[0] * n[0] + m[1] * n[1] + m[2] * n[2] < 0.0


@njit(cache=True, nogil=True)
def _merge_vertex_contacts(x, pair_points, pair_triangles, triangles, active, vertex, slot):
    """Drop one of each two contacts that are one vertex near one vertex, seen from both bodies.

    Where p (of A) projects nearest vertex q of its triangle (of B: weight above 1/2) and
    q's contact is with a triangle of A where p has that weight, both contacts constrain
    nearly the same relative motion of p and q with nearly opposite normals; Gauss-Seidel
    between two nearly parallel constraints converges only as cos^2 of their angle per pass
    (stacked cubes with nearly aligned lattices met 100 passes), and one of them holds the two
    faces together, so the contact of the higher-numbered point goes.
    ``vertex`` (pairs) and ``slot`` (particles, all -1, left so) are scratch.  Returns how
    many were dropped.
    """
    count = pair_points.shape[0]
    for k in range(count):
        vertex[k] = -1
        if active[k] == 0:
            continue
        p = pair_points[k]
        t = pair_triangles[k]
        weights = _plane(x, p, triangles[t, 0], triangles[t, 1], triangles[t, 2])[4:7]
        for corner in range(3):
            if weights[corner] > 0.5:
                vertex[k] = triangles[t, corner]
        if slot[p] < 0:
            slot[p] = k
    dropped = 0
    for k in range(count):
        q = vertex[k]
        p = pair_points[k]
        if q < 0 or p < q or slot[q] < 0:
            continue
        j = slot[q]
        if active[j] == 1 and vertex[j] == p and _opposed(x, triangles, pair_triangles[k],
                                                           pair_triangles[j]):
            active[k] = 0
            dropped += 1
    for k in range(count):
        slot[pair_points[k]] = -1
    return dropped


@njit(cache=True, nogil=True)
def resolve_pairs(x0, v0, x, v, inv_mass, pair_points, pair_triangles, triangles,
                  triangle_body, active, vertex, slot, normals, restitution, mu, threshold, tolerance, dt, slop, max_passes):
    """Impacts between bodies at the end of a step, in place on ``x`` and ``v``.

    The contacts are chosen once, at the start (``_select``).  Each contact gets an impulse J on p and
    -w_i J on vertex i (w the barycentric weights: equal and opposite, so momentum is kept)
    that makes the relative normal velocity non-approaching, and at least ``-e v0.n`` for
    an approach at the step's start faster than ``threshold``; a tangential impulse that
    stops the relative sliding, at most ``mu`` times the normal one; and a mass-weighted
    move along n that puts p on the plane, plus dt times each particle's tangential velocity
    change (as in the collider impacts: a particle stopped by friction does not creep).
    Both moves keep the centre of mass.

    Gauss-Seidel passes over the contacts, with their normals and weights of the current
    positions, until a pass moves no particle by more than ``slop`` (m, the velocity changes counted as
    dt times them) or after ``max_passes``.  ``active`` (at least as long as the pairs) is
    scratch, as are ``vertex`` (as long), ``slot`` (particles, all -1: left so) and
    ``normals`` (particles, 3: the vertex normals at the end of the step);
    ``triangle_body`` the body of each triangle.  Returns (contacts, passes, largest move of the last pass in m).
    """
    count = pair_points.shape[0]
    vertex_normals(x, triangles, normals)
    contacts = _select(x0, x, pair_points, pair_triangles, triangles, triangle_body, active,
                       tolerance, normals)
    contacts -= _merge_vertex_contacts(x, pair_points, pair_triangles, triangles, active, vertex,
                                       slot)
    passes = 0
    largest = 0.0
    for _ in range(max_passes):
        largest = 0.0
        for k in range(count):
            if active[k] == 0:
                continue
            p = pair_points[k]
            t = pair_triangles[k]
            a = triangles[t, 0]
            b = triangles[t, 1]
            c = triangles[t, 2]
            n0, n1, n2, distance, wa, wb, wc, _ = _plane(x, p, a, b, c)
            wa = min(max(wa, 0.0), 1.0)
            wb = min(max(wb, 0.0), 1.0)
            wc = min(max(wc, 0.0), 1.0)
            total = wa + wb + wc
            wa /= total
            wb /= total
            wc /= total
            ip = inv_mass[p]
            ia = wa * inv_mass[a]
            ib = wb * inv_mass[b]
            ic = wc * inv_mass[c]
            # the inverse effective mass of the pair along any direction
            w = ip + wa * ia + wb * ib + wc * ic
            if w == 0.0:
                continue  # every particle of the pair pinned
            r0 = v[p, 0] - wa * v[a, 0] - wb * v[b, 0] - wc * v[c, 0]
            r1 = v[p, 1] - wa * v[a, 1] - wb * v[b, 1] - wc * v[c, 1]
            r2 = v[p, 2] - wa * v[a, 2] - wb * v[b, 2] - wc * v[c, 2]
            vn = r0 * n0 + r1 * n1 + r2 * n2
            approach = ((v0[p, 0] - wa * v0[a, 0] - wb * v0[b, 0] - wc * v0[c, 0]) * n0
                        + (v0[p, 1] - wa * v0[a, 1] - wb * v0[b, 1] - wc * v0[c, 1]) * n1
                        + (v0[p, 2] - wa * v0[a, 2] - wb * v0[b, 2] - wc * v0[c, 2]) * n2)
            vn_new = max(vn, 0.0)
            if -approach > threshold:
                vn_new = max(vn_new, -restitution * approach)
            normal = (vn_new - vn) / w
            s0 = r0 - vn * n0
            s1 = r1 - vn * n1
            s2 = r2 - vn * n2
            slip = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
            friction = 0.0  # per unit slip: the tangential impulse is -friction * s
            if slip > 0.0 and normal > 0.0:
                friction = min(1.0 / w, mu * normal / slip)
            j0 = normal * n0 - friction * s0
            j1 = normal * n1 - friction * s1
            j2 = normal * n2 - friction * s2
            # the move: onto the plane along n, and dt times the tangential velocity change
            lift = max(-distance, 0.0) / w
            m0 = lift * n0 - dt * friction * s0
            m1 = lift * n1 - dt * friction * s1
            m2 = lift * n2 - dt * friction * s2
            change = (math.sqrt(j0 * j0 + j1 * j1 + j2 * j2) * dt
                      + math.sqrt(m0 * m0 + m1 * m1 + m2 * m2))
            largest = max(largest, change * max(ip, inv_mass[a], inv_mass[b], inv_mass[c]))
            v[p, 0] += ip * j0
            v[p, 1] += ip * j1
            v[p, 2] += ip * j2
            x[p, 0] += ip * m0
            x[p, 1] += ip * m1
            x[p, 2] += ip * m2
            v[a, 0] -= ia * j0
            v[a, 1] -= ia * j1
            v[a, 2] -= ia * j2
            x[a, 0] -= ia * m0
            x[a, 1] -= ia * m1
            x[a, 2] -= ia * m2
            v[b, 0] -= ib * j0
            v[b, 1] -= ib * j1
            v[b, 2] -= ib * j2
            x[b, 0] -= ib * m0
            x[b, 1] -= ib * m1
            x[b, 2] -= ib * m2
            v[c, 0] -= ic * j0
            v[c, 1] -= ic * j1
            v[c, 2] -= ic * j2
            x[c, 0] -= ic * m0
            x[c, 1] -= ic * m1
            x[c, 2] -= ic * m2
        passes += 1
        if largest <= slop:
            break
    return contacts, passes, largest
