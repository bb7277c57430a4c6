"""Body-on-body contact inside every stage of the explicit methods (resting contact).

Collider contact is part of each stage's right-hand side (``contact.constrain_accelerations``);
this module does the same between bodies, so that a resting stack is a fixed point of the
step instead of falling g dt^2 into the body below and being pushed out at the end of every
step.  The end-of-step impacts stay in ``body_contact``.

Once a step (``BodyStageContact.begin_step``) the rows are chosen: the (point p, triangle t)
pairs of the broad phase, over the predicted motion x0 -> x0 + dt v0 padded by the contact
tolerance, where p lies within the tolerance of t's plane, projects onto t (within the
tolerance) and t faces p's own surface (t's normal against p's vertex normal; of several such
faces of one body the most opposed).  In every stage (``constrain``) each row is the relative
motion of p and the point of t under it, with the barycentric weights w of p's projection:
coefficients (1, -w_a, -w_b, -w_c) on (p, a, b, c), normal n of t, all at the stage's
positions.  A force lambda along a row changes the accelerations by inv_mass_i coef_i lambda,
so the total force is (1 - sum w) lambda = 0: momentum is kept exactly.

Per row, with a_n the relative normal acceleration, the normal force lambda_n >= 0 is the
complementarity solution of a_n >= lo, lambda_n (a_n - lo) = 0, with
lo = min(s, s - max(d, 0) - 2 dt v_n) / dt^2 (d: distance above the plane, v_n: relative
normal velocity, s: the skin, ``SKIN_FRACTION`` of the tolerance).  A touching pair (d = s,
v_n = 0) has its approaching acceleration removed, as against a collider; a pair a few mm apart
falls freely until the step that would close the gap, whose approach is cut to what lands it on
the skin over two steps (explicit Euler's position lags its velocity by one); at most one skin
is pushed back.  Tangential: Coulomb friction up to mu lambda_n against the force that would
stop the relative sliding within the step, -(v_t / dt + a_t), as against colliders.  Rows share
particles, and where both bodies' points sample one interface they are nearly redundant, so
they are solved together in projected Gauss-Seidel sweeps: the normal forces, then friction in
the cones they give, then the normal forces again, each phase until no row is further from its
own solution than ``SLOP_FRACTION`` of the skin over the step; the derivation and the
measurements are in docs/contact.md ("Body contact in every stage").
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .body_broadphase import BodyBroadPhase

#: the sweeps stop when no row's residual (how far its acceleration is from its own solution
#: given the others) would move it by more than this fraction of the skin within the step
SLOP_FRACTION = 1e-2
#: a bound on the sweeps of each of the two phases (normal, friction); reaching it is
#: reported by ``BodyStageContact.converged``
MAX_SWEEPS = 100
#: the bound on the last normal sweeps, which only take up what friction on shared vertices
#: changed: with nearly redundant rows they converge slowly, and a stack comes to rest alike
#: after 10 or 100 of them (docs/contact.md)
RESTORE_SWEEPS = 10
#: a touching pair is held this fraction of the contact tolerance apart (1 um at the default
#: 1 cm): the end-of-step impacts have no band, and a pair left exactly on the surface is
#: inside by round-off, where the impacts' inside test near an edge can pick a side face
SKIN_FRACTION = 1e-4


@njit(inline="always")
def _face(x, p, a, b, c):
    """(unit normal of triangle (a, b, c), signed distance (m) of p to its plane, the
    barycentric weights of p's projection cut to the triangle, how far (m) the projection
    lies outside the triangle: <= 0 inside); a degenerate triangle gives distance inf."""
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
        return 0.0, 0.0, 0.0, math.inf, 0.0, 0.0, 0.0, math.inf
    n0 /= area2
    n1 /= area2
    n2 /= area2
    g0 = x[p, 0] - x[a, 0]
    g1 = x[p, 1] - x[a, 1]
    g2 = x[p, 2] - x[a, 2]
    distance = g0 * n0 + g1 * n1 + g2 * n2
    d00 = e0 * e0 + e1 * e1 + e2 * e2
    d01 = e0 * f0 + e1 * f1 + e2 * f2
    d11 = f0 * f0 + f1 * f1 + f2 * f2
    d20 = g0 * e0 + g1 * e1 + g2 * e2
    d21 = g0 * f0 + g1 * f1 + g2 * f2
    denominator = d00 * d11 - d01 * d01
    wb = (d11 * d20 - d01 * d21) / denominator
    wc = (d00 * d21 - d01 * d20) / denominator
    wa = 1.0 - wb - wc
    # a weight w_i below zero puts the projection -w_i altitudes beyond the opposite edge
    h0 = x[c, 0] - x[b, 0]
    h1 = x[c, 1] - x[b, 1]
    h2 = x[c, 2] - x[b, 2]
    outside = max(-wa * area2 / math.sqrt(h0 * h0 + h1 * h1 + h2 * h2),
                  -wb * area2 / math.sqrt(d11), -wc * area2 / math.sqrt(d00))
    wa = min(max(wa, 0.0), 1.0)
    wb = min(max(wb, 0.0), 1.0)
    wc = min(max(wc, 0.0), 1.0)
    total = wa + wb + wc
    return n0, n1, n2, distance, wa / total, wb / total, wc / total, outside


@njit(cache=True, nogil=True)
def surface_normals(x, triangles, normals):
    """normals[i] = the unit mean of the area-weighted normals of the triangles at vertex i
    (rows of particles on no triangle are left zero)."""
    normals[:] = 0.0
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
    for i in range(normals.shape[0]):
        size = math.sqrt(normals[i, 0] ** 2 + normals[i, 1] ** 2 + normals[i, 2] ** 2)
        if size > 0.0:
            normals[i, 0] /= size
            normals[i, 1] /= size
            normals[i, 2] /= size


@njit(cache=True, nogil=True)
def select_rows(x, pair_points, pair_triangles, triangles, triangle_body, normals, tolerance,
                row_points, row_triangles):
    """The rows of a step: of each point's candidate triangles of one body, the face within
    ``tolerance`` (m) of it that it projects onto and that is most against its own vertex
    normal (only faces against it: two surfaces in contact face each other; a side face beside
    the point's own side face is not a contact).  The pairs of one point are consecutive
    (``body_broadphase``).  Writes row_points[:count], row_triangles[:count]; returns count."""
    count = 0
    pairs = pair_points.shape[0]
    first = 0
    while first < pairs:
        last = first
        while last < pairs and pair_points[last] == pair_points[first]:
            last += 1
        p = pair_points[first]
        for k in range(first, last):
            body = triangle_body[pair_triangles[k]]
            seen = False
            for j in range(first, k):
                if triangle_body[pair_triangles[j]] == body:
                    seen = True
            if seen:
                continue  # this body's faces were decided with its first pair
            best = -1
            facing = 0.0
            for j in range(k, last):
                t = pair_triangles[j]
                if triangle_body[t] != body:
                    continue
                n0, n1, n2, d, _, _, _, outside = _face(x, p, triangles[t, 0], triangles[t, 1],
                                                        triangles[t, 2])
                if not (abs(d) <= tolerance and outside <= tolerance):
                    continue
                alignment = n0 * normals[p, 0] + n1 * normals[p, 1] + n2 * normals[p, 2]
                if alignment < facing:
                    best = t
                    facing = alignment
            if best >= 0:
                row_points[count] = p
                row_triangles[count] = best
                count += 1
        first = last
    return count


@njit(inline="always")
def _relative(y, ids, coef, row):
    """sum_i coef_i y[id_i]: the row's relative velocity or acceleration (3 components)."""
    r0 = 0.0
    r1 = 0.0
    r2 = 0.0
    for i in range(4):
        q = ids[row, i]
        r0 += coef[row, i] * y[q, 0]
        r1 += coef[row, i] * y[q, 1]
        r2 += coef[row, i] * y[q, 2]
    return r0, r1, r2


@njit(inline="always")
def _apply(a, ids, coef, inv_mass, row, f0, f1, f2):
    """a[id_i] += inv_mass_i coef_i f: a force f (N) along the row, equal and opposite."""
    for i in range(4):
        q = ids[row, i]
        s = inv_mass[q] * coef[row, i]
        a[q, 0] += s * f0
        a[q, 1] += s * f1
        a[q, 2] += s * f2


@njit(cache=True, nogil=True)
def constrain_rows(x, v, a, inv_mass, row_points, row_triangles, count, triangles, mu, dt,
                   skin, warm, slop, max_sweeps, restore_sweeps, ids, coef, normal, slip, weight,
                   lowest, force_n, force_t):
    """Add the rows' contact forces per mass to the stage accelerations ``a`` (m/s^2), in place.

    x, v: the stage's positions (m) and velocities (m/s); dt: the step (s); warm: start from
    the forces in ``force_n``, ``force_t`` (N, the same rows' last solution).  ``ids`` ..
    ``force_t``: per-row buffers of at least ``count`` rows.  The sweeps of each phase stop
    when no row is further than ``slop`` (m/s^2) from its own solution given the others.
    Returns (sweeps, the largest such residual of the last sweeps times dt^2, in m)."""
    inv_dt = 1.0 / dt
    for k in range(count):
        p = row_points[k]
        t = row_triangles[k]
        n0, n1, n2, d, wa, wb, wc, _ = _face(x, p, triangles[t, 0], triangles[t, 1],
                                              triangles[t, 2])
        ids[k, 0] = p
        ids[k, 1] = triangles[t, 0]
        ids[k, 2] = triangles[t, 1]
        ids[k, 3] = triangles[t, 2]
        coef[k, 0] = 1.0
        coef[k, 1] = -wa
        coef[k, 2] = -wb
        coef[k, 3] = -wc
        normal[k, 0] = n0
        normal[k, 1] = n1
        normal[k, 2] = n2
        w = 0.0
        for i in range(4):
            w += coef[k, i] * coef[k, i] * inv_mass[ids[k, i]]
        if not math.isfinite(d):
            w = 0.0  # a degenerate face: no row
        weight[k] = w
        r0, r1, r2 = _relative(v, ids, coef, k)
        vn = r0 * n0 + r1 * n1 + r2 * n2
        slip[k, 0] = (r0 - vn * n0) * inv_dt
        slip[k, 1] = (r1 - vn * n1) * inv_dt
        slip[k, 2] = (r2 - vn * n2) * inv_dt
        # the approach that would bring the gap to the skin within two steps, and at most a
        # push of one skin over them (a touching pair is held a skin apart)
        if math.isfinite(d):
            lowest[k] = min(skin, skin - max(d, 0.0) - 2.0 * dt * vn) * inv_dt * inv_dt
        else:
            lowest[k] = 0.0
        if not warm or w == 0.0:
            force_n[k] = 0.0
            force_t[k, 0] = 0.0
            force_t[k, 1] = 0.0
            force_t[k, 2] = 0.0
            continue
        # warm start: the last stage's forces, the friction turned into this tangent plane
        ft = force_t[k, 0] * n0 + force_t[k, 1] * n1 + force_t[k, 2] * n2
        force_t[k, 0] -= ft * n0
        force_t[k, 1] -= ft * n1
        force_t[k, 2] -= ft * n2
        fn = force_n[k]
        _apply(a, ids, coef, inv_mass, k, fn * n0 + force_t[k, 0], fn * n1 + force_t[k, 1],
               fn * n2 + force_t[k, 2])
    # normal forces first (a complementarity problem: converges in the accelerations even
    # where rows are nearly redundant, both bodies' points on one interface), then friction
    # in the cones they give (a convex problem), then the normal forces again: friction on a
    # triangle's vertices changes the normal acceleration of the rows that share them
    sweeps = 0
    change = 0.0
    for stage in range(3):
        phase = stage % 2
        for sweep in range(max_sweeps if stage < 2 else restore_sweeps):
            for k in range(count):
                w = weight[k]
                if w == 0.0:
                    continue  # every particle of it pinned, or not touching
                n0 = normal[k, 0]
                n1 = normal[k, 1]
                n2 = normal[k, 2]
                r0, r1, r2 = _relative(a, ids, coef, k)
                an = r0 * n0 + r1 * n1 + r2 * n2
                if phase == 0:
                    fn = max(0.0, force_n[k] + (lowest[k] - an) / w)
                    dn = fn - force_n[k]
                    force_n[k] = fn
                    if dn != 0.0:
                        _apply(a, ids, coef, inv_mass, k, dn * n0, dn * n1, dn * n2)
                    continue
                # the force that would stop the sliding within the step, cut to the cone
                s0 = -(slip[k, 0] + r0 - an * n0) / w + force_t[k, 0]
                s1 = -(slip[k, 1] + r1 - an * n1) / w + force_t[k, 1]
                s2 = -(slip[k, 2] + r2 - an * n2) / w + force_t[k, 2]
                size = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
                cone = mu * force_n[k]
                if size > cone:
                    scale = cone / size
                    s0 *= scale
                    s1 *= scale
                    s2 *= scale
                d0 = s0 - force_t[k, 0]
                d1 = s1 - force_t[k, 1]
                d2 = s2 - force_t[k, 2]
                force_t[k, 0] = s0
                force_t[k, 1] = s1
                force_t[k, 2] = s2
                if d0 != 0.0 or d1 != 0.0 or d2 != 0.0:
                    _apply(a, ids, coef, inv_mass, k, d0, d1, d2)
            # the residual in the accelerations (m/s^2): how far each row is from its own
            # solution given the others (zero for the exact solution)
            largest = 0.0
            for k in range(count):
                w = weight[k]
                if w == 0.0:
                    continue
                n0 = normal[k, 0]
                n1 = normal[k, 1]
                n2 = normal[k, 2]
                r0, r1, r2 = _relative(a, ids, coef, k)
                an = r0 * n0 + r1 * n1 + r2 * n2
                if phase == 0:
                    largest = max(largest, abs(min(an - lowest[k], w * force_n[k])))
                    continue
                s0 = -(slip[k, 0] + r0 - an * n0) / w + force_t[k, 0]
                s1 = -(slip[k, 1] + r1 - an * n1) / w + force_t[k, 1]
                s2 = -(slip[k, 2] + r2 - an * n2) / w + force_t[k, 2]
                size = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
                cone = mu * force_n[k]
                scale = cone / size if size > cone else 1.0
                e0 = scale * s0 - force_t[k, 0]
                e1 = scale * s1 - force_t[k, 1]
                e2 = scale * s2 - force_t[k, 2]
                largest = max(largest, w * math.sqrt(e0 * e0 + e1 * e1 + e2 * e2))
            sweeps += 1
            if largest <= slop:
                break
        change = max(change, largest * dt * dt)
    for k in range(count):  # the last normal sweeps may have narrowed a cone
        size = math.sqrt(force_t[k, 0] ** 2 + force_t[k, 1] ** 2 + force_t[k, 2] ** 2)
        cone = mu * force_n[k]
        if weight[k] > 0.0 and size > cone:
            scale = cone / size - 1.0
            _apply(a, ids, coef, inv_mass, k, scale * force_t[k, 0], scale * force_t[k, 1],
                   scale * force_t[k, 2])
            force_t[k, 0] *= cone / size
            force_t[k, 1] *= cone / size
            force_t[k, 2] *= cone / size
    return sweeps, change


class BodyStageContact:
    """The stage constraint between the bodies of ``model`` (several bodies), buffers built once.

    ``begin_step(x0, v0, dt, pinned)`` chooses the rows of a step; ``constrain(x, v, a, dt)``
    then adds their forces to a stage's accelerations, in place.
    """

    def __init__(self, model):
        self.model = model
        self.broad_phase = BodyBroadPhase(model)
        self.triangles = self.broad_phase.triangles
        self.inv_mass = 1.0 / np.asarray(model.mass, dtype=float)
        self._stage_inv_mass = self.inv_mass
        self._ahead = np.zeros((model.num_particles, 3))
        self._normals = np.zeros((model.num_particles, 3))
        self._allocate(max(self.broad_phase.points.size, 16))
        #: rows of the current step; the last stage's sweeps and residual (m: how far the
        #: worst row's acceleration error would move it within the step)
        self.rows = 0
        self._warm = False
        self.sweeps = 0
        self.residual = 0.0

    def _allocate(self, rows: int) -> None:
        self._row_points = np.zeros(rows, dtype=np.int64)
        self._row_triangles = np.zeros(rows, dtype=np.int64)
        self._ids = np.zeros((rows, 4), dtype=np.int64)
        self._coef = np.zeros((rows, 4))
        self._normal = np.zeros((rows, 3))
        self._slip = np.zeros((rows, 3))
        self._weight = np.zeros(rows)
        self._lowest = np.zeros(rows)
        self._force_n = np.zeros(rows)
        self._force_t = np.zeros((rows, 3))

    @property
    def parameters(self):
        """The per-pair constants: ``model.body_contact`` (friction, tolerance)."""
        return getattr(self.model, "body_contact", None) or self.model.contact

    @property
    def converged(self) -> bool:
        """Whether the last stage's sweeps met their criterion."""
        return self.residual <= SLOP_FRACTION * SKIN_FRACTION * self.parameters.tolerance

    @property
    def normal_forces(self) -> np.ndarray:
        """(rows,) N, the last stage's normal force of each row (a view)."""
        return self._force_n[:self.rows]

    def begin_step(self, x0, v0, dt: float, pinned=None) -> int:
        """Choose the rows of a step from its start ``x0`` (m), ``v0`` (m/s); returns their number.

        pinned: (N,) bool or None, particles of infinite mass (the user's pins).
        """
        c = self.parameters
        self._stage_inv_mass = self.inv_mass
        if pinned is not None and pinned.any():
            self._stage_inv_mass = np.where(pinned, 0.0, self.inv_mass)
        np.multiply(v0, dt, out=self._ahead)
        self._ahead += x0
        points, triangles = self.broad_phase.candidates(x0, self._ahead, c.tolerance)
        if points.size == 0:
            self.rows = 0
            return 0
        if points.size > self._row_points.size:
            self._allocate(2 * points.size)
        surface_normals(x0, self.triangles, self._normals)
        self.rows = select_rows(x0, points, triangles, self.triangles,
                                self.broad_phase.triangle_body, self._normals, c.tolerance,
                                self._row_points, self._row_triangles)
        # each step's first stage starts from zero forces: starting from the last step's
        # (redundant rows keep their split of the load) left a settled stack creeping
        self._warm = False
        return self.rows

    def constrain(self, x, v, a, dt: float) -> None:
        """Add the rows' contact forces per mass to a stage's accelerations ``a`` (m/s^2)."""
        if self.rows == 0:
            return
        skin = SKIN_FRACTION * self.parameters.tolerance
        self.sweeps, self.residual = constrain_rows(
            x, v, a, self._stage_inv_mass, self._row_points, self._row_triangles, self.rows,
            self.triangles, self.parameters.friction, dt, skin,
            self._warm, SLOP_FRACTION * skin / (dt * dt), MAX_SWEEPS, RESTORE_SWEEPS,
            self._ids, self._coef, self._normal, self._slip, self._weight, self._lowest,
            self._force_n, self._force_t)
        self._warm = True  # the next stage of this step: the same rows, nearly the same forces
