"""Compiled loops of the explicit methods' body-on-body contact (``body_contact``).

One pair is a boundary particle p and a surface triangle (a, b, c) of another body, with
outward unit normal n (counter-clockwise seen from outside) at the END of the step.  The
loops never allocate: the caller passes the candidates (``body_broadphase``) and the
scratch buffers, both per model.  ``resolve_pairs`` is the entry point.
"""
from __future__ import annotations

import math

from numba import njit

from .body_contact_terms import pair_vector
from .contact_law import coulomb_tangential, rebound_speed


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
def vertex_normals(x, triangles, which, normals):
    """normals[i] = the sum of the area-weighted normals of the triangles ``which`` at vertex i.

    Only the rows of their vertices are written; not normalised (only compared).
    """
    for q in range(which.shape[0]):
        t = which[q]
        for corner in range(3):
            i = triangles[t, corner]
            normals[i, 0] = 0.0
            normals[i, 1] = 0.0
            normals[i, 2] = 0.0
    for q in range(which.shape[0]):
        t = which[q]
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
def _distance_to(x, p, triangles, t):
    """The distance (m) from particle p to triangle t and the triangle's closest point."""
    r0, r1, r2, _, _, _ = pair_vector(x, p, triangles[t, 0], triangles[t, 1], triangles[t, 2])
    return math.sqrt(r0 * r0 + r1 * r1 + r2 * r2), (x[p, 0] - r0, x[p, 1] - r1, x[p, 2] - r2)


@njit(cache=True, nogil=True)
def _select(x, pair_points, pair_triangles, triangles, triangle_body, active, closest,
            normals, tolerance):
    """Sets active[k] = 1 for the pairs that resolve a point inside another body.

    Inside-ness is decided at the end of the step by the closest feature of each other body
    near the point (the sign test of Baerentzen and Aanaes 2005): c, the nearest point of that
    body's candidate triangles, and N, the sum of the normals of the triangles that share it
    (one face, the two at an edge, all at a vertex: a normal of the cone there); the point is
    inside when (p - c) . N < 0.  Then its contact is the triangle, of those whose plane it
    is behind and that share c or that it projects onto (within ``tolerance``), whose normal
    is most against the point's own vertex normal (``normals``): the face that meets its
    surface.  Unlike "behind some face whose projection contains it", this never takes a side
    face that a point merely lies behind (two stacked cubes' side faces, side by side at a
    corner, fought each other so) and never misses a point that entered past an edge (a cube
    bulging around another's edge at 50 m/s).  The pairs of one point are consecutive
    (``body_broadphase``); ``closest`` (pairs, 6) is scratch.  A point already in contact with
    a body (an earlier round) is not looked at again for that body.  Returns the number of new
    contacts.
    """
    count = pair_points.shape[0]
    contacts = 0
    first = 0
    while first < count:
        last = first
        while last < count and pair_points[last] == pair_points[first]:
            last += 1
        p = pair_points[first]
        behind = False
        for k in range(first, last):
            t = pair_triangles[k]
            plane = _plane(x, p, triangles[t, 0], triangles[t, 1], triangles[t, 2])
            closest[k, 0] = plane[0]
            closest[k, 1] = plane[1]
            closest[k, 2] = plane[2]
            closest[k, 3] = plane[3]
            closest[k, 4] = plane[7]
            behind = behind or plane[3] < 0.0
        if not behind:
            first = last
            continue  # in front of every nearby face: outside (the common case, cheaply)
        for k in range(first, last):
            body = triangle_body[pair_triangles[k]]
            seen = False
            for j in range(first, k):
                if triangle_body[pair_triangles[j]] == body:
                    seen = True
            for j in range(k, last):
                if triangle_body[pair_triangles[j]] == body and active[j] == 1:
                    seen = True  # in contact with this body since an earlier round
            if seen:
                continue  # this body's pairs were decided with its first one
            best = k
            for j in range(k, last):
                if triangle_body[pair_triangles[j]] != body:
                    continue
                closest[j, 5] = _distance_to(x, p, triangles, pair_triangles[j])[0]
                if closest[j, 5] < closest[best, 5]:
                    best = j
            near = closest[best, 5] * (1.0 + 1e-9) + 1e-12
            c = _distance_to(x, p, triangles, pair_triangles[best])[1]
            n0 = 0.0
            n1 = 0.0
            n2 = 0.0
            for j in range(k, last):
                if triangle_body[pair_triangles[j]] != body or closest[j, 5] > near:
                    continue
                closest[j, 4] = -1.0  # shares c
                n0 += closest[j, 0]
                n1 += closest[j, 1]
                n2 += closest[j, 2]
            if not (x[p, 0] - c[0]) * n0 + (x[p, 1] - c[1]) * n1 + (x[p, 2] - c[2]) * n2 < 0.0:
                continue  # outside this body
            # the contact: of this body's faces that it is behind and that it projects onto
            # (within the tolerance) or that share c, the one facing its own surface best
            # (most against its vertex normal): two surfaces in contact face each other.  At
            # the edges of two stacked cubes, a little inside each other, the nearest face is
            # a side face, and the two bodies' side faces side by side then push against
            # each other while the edges sink
            chosen = -1
            facing = math.inf
            for j in range(k, last):
                if triangle_body[pair_triangles[j]] != body:
                    continue
                if not (closest[j, 3] < 0.0 and closest[j, 4] <= tolerance):
                    continue
                alignment = (closest[j, 0] * normals[p, 0] + closest[j, 1] * normals[p, 1]
                             + closest[j, 2] * normals[p, 2])
                if alignment < facing:
                    chosen = j
                    facing = alignment
            if chosen >= 0 and active[chosen] == 0:
                active[chosen] = 1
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
def _pair_mutual_contacts(x, pair_points, pair_triangles, triangles, active, vertex, partner,
                          slot):
    """partner[k] = j where contacts k and j are one vertex near one vertex, seen from both bodies.

    Where p (of A) projects nearest vertex q of its triangle (of B: weight above 1/2) and
    q's contact is with a facing triangle of A where p has that weight, the two contacts
    constrain nearly the same relative motion of p and q: Gauss-Seidel between two nearly
    parallel constraints converges only as cos^2 of their angle per pass (stacked cubes with
    nearly aligned lattices met 100 passes), so the passes solve such a pair together
    (``_solve_two``).  Everything else has partner -1.  ``vertex`` (pairs) and ``slot``
    (particles, all -1, left so) are scratch.
    """
    count = pair_points.shape[0]
    for k in range(count):
        vertex[k] = -1
        partner[k] = -1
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
    for k in range(count):
        q = vertex[k]
        p = pair_points[k]
        if q < 0 or p < q or slot[q] < 0:
            continue
        j = slot[q]
        if (active[j] == 1 and vertex[j] == p and partner[j] < 0
                and _opposed(x, triangles, pair_triangles[k], pair_triangles[j])):
            partner[k] = j
            partner[j] = k
    for k in range(count):
        slot[pair_points[k]] = -1


@njit(inline="always")
def _row(x, p, triangles, t):
    """A contact's particles (p, a, b, c), their coefficients (1, -w) and its normal and distance."""
    a = triangles[t, 0]
    b = triangles[t, 1]
    c = triangles[t, 2]
    n0, n1, n2, distance, wa, wb, wc, _ = _plane(x, p, a, b, c)
    wa = min(max(wa, 0.0), 1.0)
    wb = min(max(wb, 0.0), 1.0)
    wc = min(max(wc, 0.0), 1.0)
    total = wa + wb + wc
    return (p, a, b, c), (1.0, -wa / total, -wb / total, -wc / total), (n0, n1, n2), distance


@njit(inline="always")
def _dot_row(y, ids, coef, n):
    """sum_i coef_i y[id_i] . n: the row's relative velocity (or position) along n."""
    total = 0.0
    for i in range(4):
        q = ids[i]
        total += coef[i] * (y[q, 0] * n[0] + y[q, 1] * n[1] + y[q, 2] * n[2])
    return total


@njit(inline="always")
def _inverse_mass(ids, coef, inv_mass):
    total = 0.0
    for i in range(4):
        total += coef[i] * coef[i] * inv_mass[ids[i]]
    return total


@njit(inline="always")
def _apply(y, ids, coef, inv_mass, g0, g1, g2):
    """y[id_i] += inv_mass_i coef_i g: an impulse g (or a positional one) along the row.

    Returns the largest change of one particle (m or m/s)."""
    largest = 0.0
    size = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
    for i in range(4):
        q = ids[i]
        f = inv_mass[q] * coef[i]
        y[q, 0] += f * g0
        y[q, 1] += f * g1
        y[q, 2] += f * g2
        largest = max(largest, abs(f) * size)
    return largest


@njit(inline="always")
def _target(v0, ids, coef, n, restitution, threshold):
    """The least relative normal velocity after the impact: the rebound of the approach -v0.n
    (``contact_law.rebound_speed``), 0 for a slow one."""
    return rebound_speed(max(-_dot_row(v0, ids, coef, n), 0.0), restitution, threshold)


@njit(inline="always")
def _friction(v, x, ids, coef, n, w, normal, mu, dt, inv_mass):
    """The Coulomb impulse against the row's relative sliding, at most mu * normal; returns the move."""
    r0 = 0.0
    r1 = 0.0
    r2 = 0.0
    for i in range(4):
        q = ids[i]
        r0 += coef[i] * v[q, 0]
        r1 += coef[i] * v[q, 1]
        r2 += coef[i] * v[q, 2]
    vn = r0 * n[0] + r1 * n[1] + r2 * n[2]
    s0 = r0 - vn * n[0]
    s1 = r1 - vn * n[1]
    s2 = r2 - vn * n[2]
    slip = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    if not (slip > 0.0 and normal > 0.0):
        return 0.0
    # per unit slip: the impulse is -friction * s, its velocity change cut to the Coulomb cone
    friction = coulomb_tangential(slip, normal * w, mu) / w
    moved = _apply(v, ids, coef, inv_mass, -friction * s0, -friction * s1, -friction * s2) * dt
    # dt times the tangential velocity change: a particle stopped by friction does not creep
    return moved + _apply(x, ids, coef, inv_mass, -dt * friction * s0, -dt * friction * s1,
                          -dt * friction * s2)


@njit(inline="always")
def _solve_one(x, v, v0, inv_mass, p, t, triangles, restitution, mu, threshold, dt):
    """One contact: normal impulse to its target, friction, lift onto the plane; returns the move."""
    ids, coef, n, distance = _row(x, p, triangles, t)
    w = _inverse_mass(ids, coef, inv_mass)
    if w == 0.0:
        return 0.0  # every particle of it pinned
    vn = _dot_row(v, ids, coef, n)
    normal = max(_target(v0, ids, coef, n, restitution, threshold) - vn, 0.0) / w
    moved = _apply(v, ids, coef, inv_mass, normal * n[0], normal * n[1], normal * n[2]) * dt
    moved += _friction(v, x, ids, coef, n, w, normal, mu, dt, inv_mass)
    lift = max(-distance, 0.0) / w
    moved += _apply(x, ids, coef, inv_mass, lift * n[0], lift * n[1], lift * n[2])
    return moved


@njit(inline="always")
def _lcp2(dkk, djj, dkj, bk, bj):
    """lambda >= 0 with D lambda + b >= 0 and lambda . (D lambda + b) = 0, D = [[dkk, dkj], [dkj, djj]]."""
    if bk >= 0.0 and bj >= 0.0:
        return 0.0, 0.0
    if dkk > 0.0:
        lk = -bk / dkk
        if lk >= 0.0 and bj + dkj * lk >= 0.0:
            return lk, 0.0
    if djj > 0.0:
        lj = -bj / djj
        if lj >= 0.0 and bk + dkj * lj >= 0.0:
            return 0.0, lj
    det = dkk * djj - dkj * dkj
    if det > 1e-12 * dkk * djj:
        lk = (-bk * djj + bj * dkj) / det
        lj = (-bj * dkk + bk * dkj) / det
        if lk >= 0.0 and lj >= 0.0:
            return lk, lj
    # (nearly) the same constraint twice: one of them carries it
    if dkk > 0.0:
        return max(-bk / dkk, 0.0), 0.0
    return 0.0, max(-bj / djj, 0.0) if djj > 0.0 else 0.0


@njit(inline="always")
def _coupling(ids, coef, jds, cof, n, m, inv_mass):
    """The off-diagonal entry of the two rows' Delassus matrix (their shared particles)."""
    total = 0.0
    for i in range(4):
        for j in range(4):
            if ids[i] == jds[j]:
                total += coef[i] * cof[j] * inv_mass[ids[i]]
    return total * (n[0] * m[0] + n[1] * m[1] + n[2] * m[2])


@njit(inline="always")
def _solve_two(x, v, v0, inv_mass, p, t, q, s, triangles, restitution, mu, threshold, dt):
    """Two contacts of the same vertex pair, solved together (a 2x2 complementarity problem)."""
    ids, coef, n, dn = _row(x, p, triangles, t)
    jds, cof, m, dm = _row(x, q, triangles, s)
    dkk = _inverse_mass(ids, coef, inv_mass)
    djj = _inverse_mass(jds, cof, inv_mass)
    if dkk == 0.0 and djj == 0.0:
        return 0.0
    dkj = _coupling(ids, coef, jds, cof, n, m, inv_mass)
    bk = _dot_row(v, ids, coef, n) - _target(v0, ids, coef, n, restitution, threshold)
    bj = _dot_row(v, jds, cof, m) - _target(v0, jds, cof, m, restitution, threshold)
    lk, lj = _lcp2(dkk, djj, dkj, bk, bj)
    moved = _apply(v, ids, coef, inv_mass, lk * n[0], lk * n[1], lk * n[2]) * dt
    moved += _apply(v, jds, cof, inv_mass, lj * m[0], lj * m[1], lj * m[2]) * dt
    if dkk > 0.0:
        moved += _friction(v, x, ids, coef, n, dkk, lk, mu, dt, inv_mass)
    if djj > 0.0:
        moved += _friction(v, x, jds, cof, m, djj, lj, mu, dt, inv_mass)
    # the lift: the same problem for the distances (a positional impulse per contact)
    ids, coef, n, dn = _row(x, p, triangles, t)
    jds, cof, m, dm = _row(x, q, triangles, s)
    lk, lj = _lcp2(dkk, djj, _coupling(ids, coef, jds, cof, n, m, inv_mass), dn, dm)
    moved += _apply(x, ids, coef, inv_mass, lk * n[0], lk * n[1], lk * n[2])
    moved += _apply(x, jds, cof, inv_mass, lj * m[0], lj * m[1], lj * m[2])
    return moved


@njit(cache=True, nogil=True)
def resolve_pairs(x0, v0, x, v, inv_mass, pair_points, pair_triangles, triangles,
                  triangle_body, active, vertex, partner, slot, closest, normals, restitution, mu,
                  threshold, tolerance, dt, slop, max_passes, max_rounds):
    """Impacts between bodies at the end of a step, in place on ``x`` and ``v``.

    Rounds: the contacts are chosen (``_select``), then resolved; a round's moves can push
    another point into a body (a face's vertices move with its contacts), so the choice is
    made again, the contacts so far kept, until a round adds none or after ``max_rounds``
    (Bridson et al. iterate collision detection and response alike).  Each contact gets an impulse
    J on p and -w_i J on vertex i (w the barycentric weights: equal and opposite, so momentum
    is kept) that makes the relative normal velocity non-approaching, and at least ``-e v0.n``
    for an approach at the step's start faster than ``threshold``; a tangential impulse that
    stops the relative sliding, at most ``mu`` times the normal one; and a mass-weighted move
    along n that puts p on the plane, plus dt times each particle's tangential velocity change
    (as in the collider impacts: a particle stopped by friction does not creep).  Both moves
    keep the centre of mass.  Two contacts of one vertex pair seen from both bodies are
    solved together (``_pair_mutual_contacts``).

    In each round, Gauss-Seidel passes over the contacts, with their normals and weights of
    the current positions, until a pass moves no particle by more than ``slop`` (m, the velocity changes
    counted as dt times them) or after ``max_passes``.  ``active``, ``vertex`` and ``partner``
    and ``closest`` (at least as long as the pairs, ``closest`` 6 columns) and ``slot``
    (particles, all -1: left so) are scratch; ``normals`` (particles, 3) holds the points'
    vertex normals (``vertex_normals``, at the end of the step);
    ``triangle_body`` is the body of each triangle.  Returns (contacts, passes in all,
    largest move of the last pass in m).
    """
    count = pair_points.shape[0]
    for k in range(count):
        active[k] = 0
    contacts = 0
    passes = 0
    largest = 0.0
    for _ in range(max_rounds):
        added = _select(x, pair_points, pair_triangles, triangles, triangle_body, active,
                        closest, normals, tolerance)
        if added == 0:
            break  # the last round's moves pushed nothing into another body
        contacts += added
        _pair_mutual_contacts(x, pair_points, pair_triangles, triangles, active, vertex,
                              partner, slot)
        for _ in range(max_passes):
            largest = 0.0
            for k in range(count):
                if active[k] == 0:
                    continue
                j = partner[k]
                if j < 0:
                    moved = _solve_one(x, v, v0, inv_mass, pair_points[k], pair_triangles[k],
                                       triangles, restitution, mu, threshold, dt)
                elif j > k:
                    moved = _solve_two(x, v, v0, inv_mass, pair_points[k], pair_triangles[k],
                                       pair_points[j], pair_triangles[j], triangles,
                                       restitution, mu, threshold, dt)
                else:
                    continue  # solved with its partner
                largest = max(largest, moved)
            passes += 1
            if largest <= slop:
                break
    return contacts, passes, largest
