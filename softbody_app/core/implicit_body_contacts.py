"""Body contact inside the implicit Euler solve: barrier, lagged friction, restitution.

The terms are those of ``body_contact_terms`` (a point-triangle log barrier and lagged
friction, added to E) and ``edge_edge_terms`` (the mollified edge-edge barrier, without
friction: see ``_lag_from_active``); this class holds their pairs and buffers and gives the solver
five hooks (``ImplicitEuler`` calls them for a model of several bodies, or of one body with
self-contact on).  Pairs are of two bodies or, with ``model.self_contact``, of one body
sharing no vertex; a same-body pair already within dhat at rest (a thin plate's neighbouring
features) is left out, since its barrier would push the rest shape apart:

* ``begin_step``: the lagged friction pairs from the start of the step (pairs inside
  dhat at x0), and Newton's starting point, the inertial prediction cut back by CCD to
  the last point on x0 -> xhat where no particle has met a triangle;
* ``sweep(x, d, length)`` before a line search: the candidate (particle, triangle) and
  (edge, edge) pairs of x -> x + length d (every particle a contact point,
  ``make_broad_phase``) (broad phase, padded by dhat, so every pair that comes inside dhat
  on the segment is among them) and the longest step along d that CCD allows: no iterate
  crosses a triangle and no two edges cross, so the barrier is finite at every iterate and
  no particle or edge enters another body;
* ``add_energy`` / ``energy`` / ``assemble``: E's barrier and friction terms over those
  candidates, their gradient, and the Hessian as (vertices, weights, 3x3 block) per pair
  for the PCG product and its block-Jacobi diagonal;
* ``relag``: after a converged solve, the friction's normal forces, normals and weights
  are taken from it; where that changes a load by more than ``_RELAG_CHANGE`` (or
  brings in a new pair) the solve goes on with them, at most ``MAX_FRICTION_LAGS`` times
  a step (the fixed point of Coulomb's law with a normal force that is itself solved for);
* ``apply_restitution``: after the solve, fast approaches (relative normal velocity at the
  start of the step beyond ``restitution_threshold``) rebound at ``-e v_approach``, by
  impulses shared by the particle and the triangle's vertices with the barycentric weights,
  equal and opposite (momentum is conserved), with Coulomb friction up to mu times the
  impulse, as the collider contacts' rebound.  It changes no position.

Buffers are sized once per model and grown (doubled) only when a step needs more pairs.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from . import body_contact_terms as terms
from . import edge_edge_terms as edge_terms
from .body_broadphase import BodyBroadPhase
from .body_ccd import accd_edge_step, accd_step
from .contact_law import coulomb_tangential, rebound_speed

#: m/s: friction's smoothing speed eps_v (IPC): relative sliding slower than this is
#: static friction (a stiff spring of reach eps_v h), faster is kinetic.  At 1e-3 m/s
#: (the collider contacts' stick speed) Newton oscillated on the friction's kink after a
#: re-lag and a 50 m/s impact (n = 4, K = 2e5 N/m, 1 ms) did not converge at any substep;
#: at 1e-2 it takes 2.5 Newton iterations a step
FRICTION_SMOOTHING_SPEED = 1e-2
#: the barrier's kappa (kg) over the particle's mass.  The barrier must stop the body
#: behind a contact, not only its particle: at 1 a 50 m/s impact at 1/60 s (n = 4)
#: squeezed the gaps to ~1e-5 m, where CCD cut every line search, and did not converge
#: in 50 iterations at any substep; at 10 it takes 24 (K = 2000 N/m) and 31 (2e5) Newton
#: iterations a step over the impact's 0.25 s, and the cube resting on a cube 3.1 a step
#: at 1/60 s (100: 53, 11 and 3.2)
BARRIER_MASS_RATIO = 10.0
#: friction re-lags a step takes at most after its first solve (each costs a solve)
MAX_FRICTION_LAGS = 2
#: relative change of a pair's load (h^2 mu lambda_n) that is worth another solve
_RELAG_CHANGE = 0.1


def _model_bodies(model) -> int:
    return len(getattr(model, "bodies", ()) or ())


def has_body_contact(model) -> bool:
    """Whether a model has body contact: several bodies, or one with self-contact on."""
    bodies = _model_bodies(model)
    return bodies > 1 or (bodies == 1 and bool(getattr(model, "self_contact", False)))


@njit(inline="always")
def _spread(x0, x1, v0, v1, v2, v3, split):
    """A bound (m) on how much the distance of the features (v0 .. v[split-1]) and
    (v[split] .. v3) changes over x0 -> x1: the largest motion on each side, relative to the
    four points' mean motion (the distance does not change under a common translation)."""
    m0 = 0.25 * (x1[v0, 0] - x0[v0, 0] + x1[v1, 0] - x0[v1, 0] + x1[v2, 0] - x0[v2, 0] + x1[v3, 0] - x0[v3, 0])
    m1 = 0.25 * (x1[v0, 1] - x0[v0, 1] + x1[v1, 1] - x0[v1, 1] + x1[v2, 1] - x0[v2, 1] + x1[v3, 1] - x0[v3, 1])
    m2 = 0.25 * (x1[v0, 2] - x0[v0, 2] + x1[v1, 2] - x0[v1, 2] + x1[v2, 2] - x0[v2, 2] + x1[v3, 2] - x0[v3, 2])
    first = 0.0
    second = 0.0
    for k, v in enumerate((v0, v1, v2, v3)):
        move = np.sqrt((x1[v, 0] - x0[v, 0] - m0) ** 2 + (x1[v, 1] - x0[v, 1] - m1) ** 2
                       + (x1[v, 2] - x0[v, 2] - m2) ** 2)
        if k < split:
            first = max(first, move)
        else:
            second = max(second, move)
    return first + second


@njit(cache=True, nogil=True)
def _near_pairs(x0, x1, rest, body, points, triangles, tri, count, dhat, reach):
    """Keep (in place, in order) the point-triangle candidates that can come within
    ``reach`` on x0 -> x1 (their distance at x0 minus a bound on its change), leaving out
    same-body pairs within dhat at rest; returns how many are kept."""
    kept = 0
    for i in range(count):
        p = points[i]
        t = triangles[i]
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        if body[p] == body[a]:
            r0, r1, r2, _wa, _wb, _wc = terms.pair_vector(rest, p, a, b, c)
            if r0 * r0 + r1 * r1 + r2 * r2 < dhat * dhat:
                continue
        r0, r1, r2, _wa, _wb, _wc = terms.pair_vector(x0, p, a, b, c)
        if np.sqrt(r0 * r0 + r1 * r1 + r2 * r2) - _spread(x0, x1, p, a, b, c, 1) > reach:
            continue
        points[kept] = p
        triangles[kept] = t
        kept += 1
    return kept


@njit(cache=True, nogil=True)
def _near_edge_pairs(x0, x1, rest, body, first, second, edges, count, dhat, reach):
    """As ``_near_pairs`` for edge-edge candidates."""
    kept = 0
    for i in range(count):
        e = first[i]
        f = second[i]
        a0, a1, b0, b1 = edges[e, 0], edges[e, 1], edges[f, 0], edges[f, 1]
        if body[a0] == body[b0]:
            r0, r1, r2, _s, _t = edge_terms.edge_pair_vector(rest, a0, a1, b0, b1)
            if r0 * r0 + r1 * r1 + r2 * r2 < dhat * dhat:
                continue
        r0, r1, r2, _s, _t = edge_terms.edge_pair_vector(x0, a0, a1, b0, b1)
        if np.sqrt(r0 * r0 + r1 * r1 + r2 * r2) - _spread(x0, x1, a0, a1, b0, b1, 2) > reach:
            continue
        first[kept] = e
        second[kept] = f
        kept += 1
    return kept


@njit(cache=True, nogil=True)
def _nonrigid_motion(x0, x1, rest, start, stop):
    """(deviation, spread) (m) of particles start..stop: the largest distance at x0 from a
    rigid motion of the rest shape (Kabsch's best fit; any rotation would bound it), and the
    largest motion over x0 -> x1 relative to their mean motion."""
    n = stop - start
    c = np.zeros(3)
    c_rest = np.zeros(3)
    m = np.zeros(3)
    for i in range(start, stop):
        for k in range(3):
            c[k] += x0[i, k] / n
            c_rest[k] += rest[i, k] / n
            m[k] += (x1[i, k] - x0[i, k]) / n
    h = np.zeros((3, 3))
    for i in range(start, stop):
        for j in range(3):
            for k in range(3):
                h[j, k] += (rest[i, j] - c_rest[j]) * (x0[i, k] - c[k])
    u, _s, vt = np.linalg.svd(h)
    r = u @ vt
    if np.linalg.det(r) < 0.0:
        for k in range(3):
            vt[2, k] = -vt[2, k]
        r = u @ vt
    deviation = 0.0
    spread = 0.0
    for i in range(start, stop):
        e = 0.0
        f = 0.0
        for k in range(3):
            rotated = (rest[i, 0] - c_rest[0]) * r[0, k] + (rest[i, 1] - c_rest[1]) * r[1, k] \
                + (rest[i, 2] - c_rest[2]) * r[2, k]
            e += (x0[i, k] - c[k] - rotated) ** 2
            f += (x1[i, k] - x0[i, k] - m[k]) ** 2
        deviation = max(deviation, e)
        spread = max(spread, f)
    return np.sqrt(deviation), np.sqrt(spread)


@njit(cache=True, nogil=True)
def _rest_distances(rest, body, points, triangles, tri):
    """Rest distance of each same-body point-triangle pair (inf for two bodies)."""
    out = np.full(points.size, np.inf)
    for i in range(points.size):
        p, t = points[i], triangles[i]
        if body[p] == body[tri[t, 0]]:
            r0, r1, r2, _wa, _wb, _wc = terms.pair_vector(rest, p, tri[t, 0], tri[t, 1], tri[t, 2])
            out[i] = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    return out


@njit(cache=True, nogil=True)
def _rest_edge_distances(rest, body, first, second, edges):
    """Rest distance of each same-body edge pair (inf for two bodies)."""
    out = np.full(first.size, np.inf)
    for i in range(first.size):
        e, f = first[i], second[i]
        if body[edges[e, 0]] == body[edges[f, 0]]:
            r0, r1, r2, _s, _t = edge_terms.edge_pair_vector(rest, edges[e, 0], edges[e, 1],
                                                             edges[f, 0], edges[f, 1])
            out[i] = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    return out


@njit(cache=True, nogil=True)
def _restitution(x, v0, v, inv_mass, points, triangles, tri, active, n_active, dhat,
                 restitution, friction, threshold):
    """Gauss-Seidel rebound impulses over the active pairs; returns how many rebounded."""
    count = 0
    for j in range(n_active):
        i = active[j]
        p = points[i]
        t = triangles[i]
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        r0, r1, r2, wa, wb, wc = terms.pair_vector(x, p, a, b, c)
        d = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        if d >= dhat or d <= 0.0:
            continue
        n0, n1, n2 = r0 / d, r1 / d, r2 / d
        approach = ((v0[p, 0] - wa * v0[a, 0] - wb * v0[b, 0] - wc * v0[c, 0]) * n0
                    + (v0[p, 1] - wa * v0[a, 1] - wb * v0[b, 1] - wc * v0[c, 1]) * n1
                    + (v0[p, 2] - wa * v0[a, 2] - wb * v0[b, 2] - wc * v0[c, 2]) * n2)
        target = rebound_speed(max(-approach, 0.0), restitution, threshold)
        if not target > 0.0:
            continue
        rv0 = v[p, 0] - wa * v[a, 0] - wb * v[b, 0] - wc * v[c, 0]
        rv1 = v[p, 1] - wa * v[a, 1] - wb * v[b, 1] - wc * v[c, 1]
        rv2 = v[p, 2] - wa * v[a, 2] - wb * v[b, 2] - wc * v[c, 2]
        vn = rv0 * n0 + rv1 * n1 + rv2 * n2
        if vn >= target:
            continue
        k = inv_mass[p] + wa * wa * inv_mass[a] + wb * wb * inv_mass[b] + wc * wc * inv_mass[c]
        jn = (target - vn) / k  # N s
        t0, t1, t2 = rv0 - vn * n0, rv1 - vn * n1, rv2 - vn * n2
        vt = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        jt = coulomb_tangential(vt, jn * k, friction) * vt / k  # at most mu times the normal impulse
        i0 = jn * n0
        i1 = jn * n1
        i2 = jn * n2
        if vt > 0.0:
            i0 -= jt * t0 / vt
            i1 -= jt * t1 / vt
            i2 -= jt * t2 / vt
        for vert, wgt in ((p, -1.0), (a, wa), (b, wb), (c, wc)):
            s = -wgt * inv_mass[vert]
            v[vert, 0] += s * i0
            v[vert, 1] += s * i1
            v[vert, 2] += s * i2
        count += 1
    return count


@njit(cache=True, nogil=True)
def _lag_pairs(x, points, triangles, tri, active, n_active, dhat, kappa, mu, ends, weights, normal, load):
    """The friction pairs of the active barrier pairs at x: vertices, weights c, normal and
    load h^2 mu lambda_n = mu (-kappa b'(d))."""
    for j in range(n_active):
        i = active[j]
        p = points[i]
        t = triangles[i]
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        r0, r1, r2, wa, wb, wc = terms.pair_vector(x, p, a, b, c)
        d = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        ends[j, 0], ends[j, 1], ends[j, 2], ends[j, 3] = p, a, b, c
        weights[j, 0], weights[j, 1], weights[j, 2], weights[j, 3] = 1.0, -wa, -wb, -wc
        normal[j, 0], normal[j, 1], normal[j, 2] = r0 / d, r1 / d, r2 / d
        load[j] = -mu * kappa[p] * terms.barrier_derivative(d, dhat)


@njit(cache=True, nogil=True)
def _edge_restitution(x, v0, v, inv_mass, first, second, edges, active, n_active, dhat,
                      restitution, friction, threshold):
    """``_restitution`` for the active edge pairs (weights c of the closest points)."""
    count = 0
    c = np.empty(4)
    verts = np.empty(4, dtype=np.int64)
    for j in range(n_active):
        i = active[j]
        ea, eb = first[i], second[i]
        verts[0], verts[1], verts[2], verts[3] = edges[ea, 0], edges[ea, 1], edges[eb, 0], edges[eb, 1]
        r0, r1, r2, s, t = edge_terms.edge_pair_vector(x, verts[0], verts[1], verts[2], verts[3])
        d = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        if d >= dhat or d <= 0.0:
            continue
        c[0], c[1], c[2], c[3] = 1.0 - s, s, t - 1.0, -t
        n0, n1, n2 = r0 / d, r1 / d, r2 / d
        approach = 0.0
        rv0 = rv1 = rv2 = 0.0
        k = 0.0
        for q in range(4):
            w = verts[q]
            approach += c[q] * (v0[w, 0] * n0 + v0[w, 1] * n1 + v0[w, 2] * n2)
            rv0 += c[q] * v[w, 0]
            rv1 += c[q] * v[w, 1]
            rv2 += c[q] * v[w, 2]
            k += c[q] * c[q] * inv_mass[w]
        target = rebound_speed(max(-approach, 0.0), restitution, threshold)
        if not target > 0.0:
            continue
        vn = rv0 * n0 + rv1 * n1 + rv2 * n2
        if vn >= target or k <= 0.0:
            continue
        jn = (target - vn) / k
        t0, t1, t2 = rv0 - vn * n0, rv1 - vn * n1, rv2 - vn * n2
        vt = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        jt = coulomb_tangential(vt, jn * k, friction) * vt / k
        i0, i1, i2 = jn * n0, jn * n1, jn * n2
        if vt > 0.0:
            i0 -= jt * t0 / vt
            i1 -= jt * t1 / vt
            i2 -= jt * t2 / vt
        for q in range(4):
            w = verts[q]
            sc = c[q] * inv_mass[w]
            v[w, 0] += sc * i0
            v[w, 1] += sc * i1
            v[w, 2] += sc * i2
        count += 1
    return count


def pair_matrix(ends, weights, blocks, num_particles):
    """sum_P G_P^T A_P G_P as a (3N, 3N) SciPy CSR matrix (for checks; the solver applies it
    matrix-free, ``pcg.pair_product``)."""
    import scipy.sparse as sp

    from .sparsity import full_blocks

    a = full_blocks(np.asarray(blocks))                       # (P, 3, 3)
    c = np.asarray(weights)
    data = c[:, :, None, None, None] * c[:, None, :, None, None] * a[:, None, None]  # (P, 4, 4, 3, 3)
    rows = 3 * np.asarray(ends)[:, :, None, None, None] + np.arange(3)[:, None]
    cols = 3 * np.asarray(ends)[:, None, :, None, None] + np.arange(3)[None, :]
    rows, cols = np.broadcast_arrays(rows, cols)
    shape = (3 * num_particles, 3 * num_particles)
    return sp.csr_matrix((data.ravel(), (rows.ravel(), cols.ravel())), shape=shape)


def make_broad_phase(model):
    """The shared broad phase (``body_broadphase``) with EVERY particle a contact point, not
    only the boundary ones: a body crushed by an impact pushes its interior particles through
    its own surface (a 50 m/s impact of the default cube put an interior particle inside the
    other cube at 1 ms), and only a point that is a contact point cannot enter another body.
    Interior particles lie a lattice spacing inside their surface, so they only become
    candidates where a body is crushed."""
    return BodyBroadPhase(model, points=np.arange(model.num_particles))


class BodyContacts:
    """The body-contact terms of one model's implicit solve, with their buffers."""

    def __init__(self, model, broad_phase=None):
        self.model = model
        c = model.body_contact
        self.dhat = float(c.tolerance)           # m: the barrier's reach
        self.mu = float(c.friction)
        self.restitution = float(c.restitution)
        self.threshold = float(c.restitution_threshold)
        self.kappa = BARRIER_MASS_RATIO * np.ascontiguousarray(model.mass, dtype=float)  # kg: see body_contact_terms
        self.inv_mass = 1.0 / self.kappa
        self.triangles = np.ascontiguousarray(model.surface_triangles, dtype=np.int64)
        self.broad_phase = make_broad_phase(model) if broad_phase is None else broad_phase
        self.edges = self.broad_phase.edges
        self._rest = np.ascontiguousarray(model.rest_positions, dtype=float)
        self._body = np.ascontiguousarray(model.body, dtype=np.int64)
        self.eps_root = np.zeros(self.edges.shape[0])   # sqrt of eps_x's share of each edge
        edge_terms.rest_mollifier_thresholds(self._rest, self.edges, self.eps_root)
        self._self_contact = self.broad_phase.self_contact
        self._self_reach = self._rest_self_distance() if self._self_contact else 0.0
        self._body_ranges = ([(b.start, b.stop) for b in model.bodies] if model.bodies
                             else [(0, model.num_particles)])
        size = max(64, 4 * len(model.boundary_particles))
        self._alloc_pairs(size)
        self.edge_active = np.zeros(size, dtype=np.int64)
        self._alloc_friction(size)
        self._alloc_hessian(2 * size)
        self._active_count = np.zeros(1, dtype=np.int64)
        self.points = np.zeros(0, dtype=np.int64)
        self.cand_triangles = np.zeros(0, dtype=np.int64)
        self.first = np.zeros(0, dtype=np.int64)
        self.second = np.zeros(0, dtype=np.int64)
        self.n_active = 0
        self.n_edge_active = 0
        self.n_friction = 0
        self.lags = 0
        self.eps = 0.0
        self.counters = {"candidates": 0, "edge_candidates": 0, "ccd_cuts": 0, "friction_lags": 0,
                         "rebounds": 0}

    def _alloc_pairs(self, size):
        self.active = np.zeros(size, dtype=np.int64)

    def _alloc_friction(self, size):
        self.f_ends = np.zeros((size, 4), dtype=np.int64)
        self.f_weights = np.zeros((size, 4))
        self.f_normal = np.zeros((size, 3))
        self.f_load = np.zeros(size)

    def _alloc_hessian(self, size):
        self.h_ends = np.zeros((size, 4), dtype=np.int64)
        self.h_weights = np.zeros((size, 4))
        self.h_blocks = np.zeros((size, 6))

    # --- candidates and CCD -------------------------------------------------------------
    def _rest_self_distance(self) -> float:
        """m: the closest that two same-body features kept as self pairs (sharing no vertex,
        at least dhat apart) are at rest, at most the shortest spring (the search's reach)."""
        rest = self._rest
        lengths = np.asarray(self.model.rest_length)
        reach = float(lengths.min()) if lengths.size else 0.0
        if not reach > self.dhat:
            return 0.0
        points, triangles = self.broad_phase.candidates(rest, rest, reach)
        first, second = self.broad_phase.edge_candidates(rest, rest, reach)
        closest = reach
        for size, distances in ((points.size, lambda: _rest_distances(rest, self._body, points, triangles, self.triangles)),
                                (first.size, lambda: _rest_edge_distances(rest, self._body, first, second, self.edges))):
            if size:
                d = distances()
                d = d[d >= self.dhat]
                if d.size:
                    closest = min(closest, float(d.min()))
        return closest

    def _self_pairs_possible(self, x0, x1) -> bool:
        """Whether some same-body pair can come within 2 dhat on x0 -> x1: each body's
        deviation from a rigid motion of its rest shape at x0 (twice: both sides of a pair)
        plus its particles' largest motion relative to its mean motion (twice) must reach
        the closest rest self distance less 2 dhat; otherwise no self pair passes the
        narrow filter and the self-contact search is skipped."""
        margin = self._self_reach - 2.0 * self.dhat
        if margin <= 0.0:
            return True
        for start, stop in self._body_ranges:
            deviation, spread = _nonrigid_motion(x0, x1, self._rest, start, stop)
            if 2.0 * deviation + 2.0 * spread >= margin:
                return True
        return False

    def _candidates(self, x0, x1):
        """Both kinds of candidate pairs of x0 -> x1 that can come within dhat on it (with a
        dhat to spare), without same-body rest neighbours."""
        if self._self_contact:
            self.broad_phase.self_contact = self._self_pairs_possible(x0, x1)
        points, triangles = self.broad_phase.candidates(x0, x1, self.dhat)
        first, second = self.broad_phase.edge_candidates(x0, x1, self.dhat)
        # the boxes hold every pair that may meet; most are a spacing apart and cannot within
        # one sweep, so the CCD and the line search's energies need not visit them
        reach = 2.0 * self.dhat
        kept = _near_pairs(x0, x1, self._rest, self._body, points, triangles, self.triangles,
                           points.size, self.dhat, reach)
        points, triangles = points[:kept], triangles[:kept]
        kept = _near_edge_pairs(x0, x1, self._rest, self._body, first, second, self.edges,
                                first.size, self.dhat, reach)
        first, second = first[:kept], second[:kept]
        self.points, self.cand_triangles = points, triangles
        self.first, self.second = first, second
        self.counters["candidates"] += points.size
        self.counters["edge_candidates"] += first.size

    def cover(self, x):
        """Candidates around the point x (pairs within dhat of it)."""
        self._candidates(x, x)

    def sweep(self, x, d, length=1.0) -> float:
        """Candidates of x -> x + length d and the largest step t <= length along d on
        which no pair meets (CCD)."""
        self._candidates(x, x + length * d)
        t = length
        if self.points.size:
            t = accd_step(x, d, self.points, self.cand_triangles, self.triangles, self.points.size, t)
        if self.first.size and t > 0.0:
            t = accd_edge_step(x, d, self.first, self.second, self.edges, self.first.size, t)
        if t < length:
            self.counters["ccd_cuts"] += 1
        return t

    def begin_step(self, x0, xhat, h):
        """Lag friction at x0 and return Newton's feasible start on x0 -> xhat."""
        self.eps = FRICTION_SMOOTHING_SPEED * h
        self.lags = 0
        # the sweep's candidates hold every pair within dhat at x0 as well: one broad phase
        d = xhat - x0
        t = self.sweep(x0, d, 1.0)
        self.n_friction = 0
        self._active_at(x0)
        self._lag_from_active(x0)
        return xhat.copy() if t >= 1.0 else x0 + t * d

    # --- E's terms ----------------------------------------------------------------------
    def _active_at(self, x):
        """E's barrier at x over the candidates, listing the active pairs (grad discarded)."""
        scratch = np.zeros_like(x)
        return self.add_energy(x, None, scratch)

    def _edge_energy(self, x, grad, want_grad):
        if not self.first.size:
            self._active_count[0] = 0
            return 0.0
        return edge_terms.edge_barrier_energy(x, self.first, self.second, self.edges, self.first.size,
                                              self.dhat, self.kappa, self.eps_root, grad, want_grad,
                                              self.edge_active, self._active_count)

    def add_energy(self, x, x0, grad) -> float:
        """Barrier and friction energy at x (kg m^2), their gradient added into grad;
        records the active barrier pairs for ``assemble``.  (x0 None: barrier only.)"""
        args = (x, self.points, self.cand_triangles, self.triangles, self.points.size, self.dhat, self.kappa)
        energy = terms.barrier_energy(*args, grad, True, self.active, self._active_count)
        n = int(self._active_count[0])
        if n > self.active.size:
            # the list overflowed (the gradient holds every pair): grow it, list them again
            self._alloc_pairs(2 * n)
            terms.barrier_energy(*args, np.zeros_like(grad), True, self.active, self._active_count)
        self.n_active = n
        energy += self._edge_energy(x, grad, True)
        n = int(self._active_count[0])
        if n > self.edge_active.size:
            self.edge_active = np.zeros(2 * n, dtype=np.int64)
            self._edge_energy(x, np.zeros_like(grad), True)
        self.n_edge_active = n
        if x0 is not None and self.n_friction:
            energy += terms.friction_energy(x, x0, self.f_ends, self.f_weights, self.f_normal, self.f_load,
                                            self.n_friction, self.eps, grad, True)
        return energy

    def energy(self, x, x0) -> float:
        """Barrier and friction energy at x alone (the line search's trial points)."""
        energy = terms.barrier_energy(x, self.points, self.cand_triangles, self.triangles, self.points.size,
                                      self.dhat, self.kappa, x, False, self.active, self._active_count)
        if np.isfinite(energy):
            energy += self._edge_energy(x, x, False)
        if self.n_friction and np.isfinite(energy):
            energy += terms.friction_energy(x, x0, self.f_ends, self.f_weights, self.f_normal, self.f_load,
                                            self.n_friction, self.eps, x, False)
        return energy

    def assemble(self, x, x0, diagonal):
        """The pair Hessian (barrier pairs active at the last ``add_energy``: point-triangle,
        then edge-edge; then friction pairs) as (ends, weights, blocks) views; their diagonal
        shares go into diagonal."""
        n, e, f = self.n_active, self.n_edge_active, self.n_friction
        total = n + e + f
        if total > self.h_ends.shape[0]:
            self._alloc_hessian(2 * total)
        terms.barrier_blocks(x, self.points, self.cand_triangles, self.triangles, self.active, n,
                             self.dhat, self.kappa, self.h_ends, self.h_weights, self.h_blocks, 0)
        if e:
            edge_terms.edge_barrier_blocks(x, self.first, self.second, self.edges, self.edge_active, e,
                                           self.dhat, self.kappa, self.eps_root, self.h_ends,
                                           self.h_weights, self.h_blocks, n)
        if f:
            self.h_ends[n + e:total] = self.f_ends[:f]
            self.h_weights[n + e:total] = self.f_weights[:f]
            terms.friction_blocks(x, x0, self.f_ends, self.f_weights, self.f_normal, self.f_load, f,
                                  self.eps, self.h_blocks, n + e)
        terms.add_pair_diagonal(self.h_ends, self.h_weights, self.h_blocks, total, diagonal)
        return self.h_ends[:total], self.h_weights[:total], self.h_blocks[:total]

    # --- friction's lag -----------------------------------------------------------------
    def _lag_from_active(self, x):
        # friction on the point-triangle pairs only: lagged on the edge pairs as well, a
        # 50 m/s impact (n = 4, 1/60 s) stalled Newton in every substep; the point-triangle
        # pairs of the same faces carry the faces' friction
        n = self.n_active
        if n > self.f_load.size:
            self._alloc_friction(2 * n)
        _lag_pairs(x, self.points, self.cand_triangles, self.triangles, self.active, n, self.dhat,
                   self.kappa, self.mu, self.f_ends, self.f_weights, self.f_normal, self.f_load)
        self.n_friction = n if self.mu > 0.0 else 0

    def _point_loads(self):
        """Each particle's summed friction load as the pairs' point (kg m)."""
        f = self.n_friction
        return np.bincount(self.f_ends[:f, 0], self.f_load[:f], minlength=self.kappa.size)

    def relag(self, x) -> bool:
        """Friction lagged from the solve x; True where that changed the particles' loads by
        more than _RELAG_CHANGE of their total, or brought in new pairs (solve again; at
        most MAX_FRICTION_LAGS a step)."""
        if self.mu <= 0.0 or self.lags >= MAX_FRICTION_LAGS:
            return False
        before = self._point_loads()
        self.refresh(x)
        self._lag_from_active(x)
        after = self._point_loads()
        scale = max(before.sum(), after.sum(), 1e-300)
        if np.abs(after - before).sum() <= _RELAG_CHANGE * scale:
            return False
        self.lags += 1
        self.counters["friction_lags"] += 1
        return True

    def refresh(self, x):
        """Candidates and active pairs at x."""
        self.cover(x)
        self._active_at(x)

    # --- after the solve ----------------------------------------------------------------
    def apply_restitution(self, x, v0, v) -> int:
        """Rebound impulses of the pairs active at x (in place on v); returns their number."""
        self.refresh(x)
        count = _restitution(x, v0, v, self.inv_mass, self.points, self.cand_triangles, self.triangles,
                             self.active, self.n_active, self.dhat, self.restitution, self.mu,
                             self.threshold)
        if self.n_edge_active:
            count += _edge_restitution(x, v0, v, self.inv_mass, self.first, self.second, self.edges,
                                       self.edge_active, self.n_edge_active, self.dhat,
                                       self.restitution, self.mu, self.threshold)
        self.counters["rebounds"] += count
        return self.n_active + self.n_edge_active
