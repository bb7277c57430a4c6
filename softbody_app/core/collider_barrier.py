"""Collider contact as terms of the incremental potential: a log barrier and lagged friction.

A particle i at signed distance d (m) from a collider (plane, sphere or bowl: the one
geometry of ``contact_kernels._geometry``) adds to E (``implicit_terms``)

* the **barrier** kappa_i b(d), b the body contact's IPC barrier (``body_contact_terms``)
  with dhat the contact tolerance: zero beyond dhat, infinite at the surface, so that with
  a line search whose steps never reach a surface (``particle_bounds``, ``clipped_step``)
  no iterate enters a collider.  kappa_i = h^2 m_i g / -b'(REST_GAP) (kg, ``barrier_stiffness``) makes the
  barrier a force law of its own, kappa b / h^2, independent of the step: a particle
  carrying only its own weight rests REST_GAP above the surface, one carrying a column of
  k particles about REST_GAP / k (b'(d) ~ -dhat^2 / d there), so the body rests on the
  surface within a small fraction of its sag;
* lagged **friction** L f0(|u|), u = (I - n n^T)(x_i - x0_i), with the normal n and the load
  L = mu kappa_i (-b'(d_lag)) (h^2 mu lambda_n) frozen at a lag point (the step's start,
  then a converged solve that an impact changed), f0 IPC's smoothing of |u| below eps = FRICTION_SMOOTHING_SPEED
  h: a stiff spring below (static friction), Coulomb's mu lambda_n beyond it.

The Hessian of both is one 3x3 block per (particle, collider): the barrier's
kappa b''(d) n n^T plus, for the bowl, the curvature term kappa b'(d) grad^2 d (exact for
the plane and the bowl; for the sphere that term is negative, and leaving it out keeps the
block positive semi-definite) and the friction's exact block.  They are handed to PCG as
"pairs" of one particle (ends i, weights (1, 0, 0, 0)), the form of the body-contact pairs,
so the product and the block-Jacobi diagonal take them with no code of their own.

After the solve, ``apply_restitution`` adds the rebound of the shared law to each contact's
normal velocity, in proportion to the approach the barrier stopped, with Coulomb friction
on that impulse.  Maths and measurements: docs/implicit-contact.md, "collider barrier".
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import body_contact_terms as terms
from .collider_geometry import BOWL, PLANE, SPHERE, geometry as _geometry
from .contact_law import coulomb_fractions, rebound_speeds

#: m: the height above the surface at which a particle carrying only its own weight rests
#: (one carrying k particles' weight rests at REST_GAP / k); sets kappa
REST_GAP = 1e-5
#: m/s: friction's smoothing speed eps_v.  Below it friction is a stiff spring, so a body
#: held by static friction creeps at a fraction of eps_v; small enough that a body just
#: inside the cone creeps less than the sticking test allows (docs/implicit-contact.md, 8)
FRICTION_SMOOTHING_SPEED = 4e-4
#: a line-search step closes at most this fraction of any particle's gap to a collider
#: (IPC's conservative CCD), so the barrier stays finite at every iterate
CCD_FRACTION = 0.9
#: m/s^2: the acceleration whose load kappa is scaled to where a scene has no gravity
_G_MIN = 1.0


@njit(cache=True, nogil=True)
def barrier_energy(kinds, params, x, x0, dhat, kappa, grad, want_grad, active, active_collider):
    """sum over particles and colliders of kappa_i b(d); with ``want_grad`` adds the gradient
    kappa b'(d) n into grad and lists the (particle, collider) pairs inside dhat in
    active / active_collider.  Returns (energy, count); energy is inf where a particle with
    kappa > 0 is on or inside a surface."""
    energy = 0.0
    count = 0
    for c in range(kinds.shape[0]):
        p = params[c]
        for i in range(x.shape[0]):
            k = kappa[i]
            if k == 0.0:
                continue
            d, n0, n1, n2 = _geometry(kinds[c], p, x, x0, i)
            if not d < dhat:
                continue
            if d <= 0.0:
                return math.inf, count
            energy += k * terms.barrier(d, dhat)
            if want_grad:
                s = k * terms.barrier_derivative(d, dhat)
                grad[i, 0] += s * n0
                grad[i, 1] += s * n1
                grad[i, 2] += s * n2
                active[count] = i
                active_collider[count] = c
            count += 1
    return energy, count


@njit(cache=True, nogil=True)
def barrier_blocks(kinds, params, x, x0, dhat, kappa, active, active_collider, count, ends, weights, blocks):
    """The barrier's Hessian blocks of the listed pairs (exact but for a sphere's negative
    curvature term), rows 0..count of ends (P, 4), weights (P, 4) and blocks (P, 6)."""
    for j in range(count):
        i = active[j]
        d, n0, n1, n2 = _geometry(kinds[active_collider[j]], params[active_collider[j]], x, x0, i)
        s = kappa[i] * terms.barrier_curvature(d, dhat) if d > 0.0 else 0.0
        # inside the bowl the surface curves towards the particle: kappa b' grad^2 d =
        # -kappa b' (I - n n^T) / r is positive there, and without it the tangential steps
        # of a particle pressed into the shell overshoot
        t = 0.0
        if kinds[active_collider[j]] == BOWL and d > 0.0:
            t = -kappa[i] * terms.barrier_derivative(d, dhat) / (params[active_collider[j]][3] - d)
        ends[j, 0] = ends[j, 1] = ends[j, 2] = ends[j, 3] = i
        weights[j, 0] = 1.0
        weights[j, 1] = weights[j, 2] = weights[j, 3] = 0.0
        blocks[j, 0] = (s - t) * n0 * n0 + t
        blocks[j, 1] = (s - t) * n0 * n1
        blocks[j, 2] = (s - t) * n0 * n2
        blocks[j, 3] = (s - t) * n1 * n1 + t
        blocks[j, 4] = (s - t) * n1 * n2
        blocks[j, 5] = (s - t) * n2 * n2 + t


@njit(cache=True, nogil=True)
def lag_friction(kinds, params, x, x0, dhat, kappa, mu, active, active_collider, count,
                 ends, weights, normal, load):
    """Friction pairs lagged at x: each listed pair's normal and load L = mu kappa (-b'(d))."""
    for j in range(count):
        i = active[j]
        d, n0, n1, n2 = _geometry(kinds[active_collider[j]], params[active_collider[j]], x, x0, i)
        ends[j, 0] = ends[j, 1] = ends[j, 2] = ends[j, 3] = i
        weights[j, 0] = 1.0
        weights[j, 1] = weights[j, 2] = weights[j, 3] = 0.0
        normal[j, 0], normal[j, 1], normal[j, 2] = n0, n1, n2
        load[j] = -mu * kappa[i] * terms.barrier_derivative(d, dhat)


@njit(inline="always")
def _first_root(a, b, c, inside):
    """Smallest t > 0 with a t^2 + 2 b t + c = 0, or inf: for a point outside the sphere of
    the root (c > 0) the entry, for one inside (c < 0, ``inside``) the exit."""
    if a <= 0.0:
        return math.inf
    disc = b * b - a * c
    if disc < 0.0:
        return math.inf
    root = math.sqrt(disc)
    if inside:
        return (-b + root) / a
    if b >= 0.0:
        return math.inf
    return c / (-b + root)   # (-b - root) / a without cancellation


@njit(inline="always")
def _particle_bound(kind, p, x, dx, i, fraction):
    """The largest t on x_i + t dx_i before particle i closes ``fraction`` of its gap to
    the collider (inf if never; exact for planes, spheres and bowls)."""
    if kind == PLANE:
        d = (x[i, 0] - p[0]) * p[3] + (x[i, 1] - p[1]) * p[4] + (x[i, 2] - p[2]) * p[5]
        closing = -(dx[i, 0] * p[3] + dx[i, 1] * p[4] + dx[i, 2] * p[5])
        if closing > 0.0 and d > 0.0:
            return fraction * d / closing
        return math.inf
    y0, y1, y2 = x[i, 0] - p[0], x[i, 1] - p[1], x[i, 2] - p[2]
    r = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    a = dx[i, 0] * dx[i, 0] + dx[i, 1] * dx[i, 1] + dx[i, 2] * dx[i, 2]
    b = y0 * dx[i, 0] + y1 * dx[i, 1] + y2 * dx[i, 2]
    if kind == SPHERE:
        d = r - p[3]
        if d <= 0.0:
            return math.inf
        rho = p[3] + (1.0 - fraction) * d   # the sphere the step may not enter
        return _first_root(a, b, r * r - rho * rho, False)
    d = p[3] - r   # bowl
    if d <= 0.0:
        return math.inf   # outside the shell: the barrier is inf there or does not apply
    rho = p[3] - (1.0 - fraction) * d   # the sphere the step may not leave
    s = _first_root(a, b, r * r - rho * rho, True)
    if x[i, 1] + s * dx[i, 1] <= p[1]:   # the shell exists only below its rim
        return s
    return math.inf


@njit(cache=True, nogil=True)
def particle_bounds(kinds, params, x, dx, fraction, kappa, out):
    """Each particle's own bound (``_particle_bound`` over the colliders) into out (N,)."""
    for i in range(x.shape[0]):
        t = math.inf
        if kappa[i] != 0.0:
            for c in range(kinds.shape[0]):
                t = min(t, _particle_bound(kinds[c], params[c], x, dx, i, fraction))
        out[i] = t


@njit(cache=True, nogil=True)
def clipped_step(x, dx, alpha, bounds, out):
    """out = x_i + min(alpha, bounds_i) dx_i: the step alpha with each particle stopped at its
    own bound, a feasible point for every alpha (the line x + alpha dx up to the smallest
    bound, bent beyond it)."""
    for i in range(x.shape[0]):
        t = min(alpha, bounds[i])
        for k in range(3):
            out[i, k] = x[i, k] + t * dx[i, k]


def _kernels(colliders):
    """(kinds (C,), params (C, 7)) of the colliders, for the loops above."""
    kinds = np.array([c.kernel[0] for c in colliders], dtype=np.int64)
    params = np.zeros((len(colliders), 7))
    for row, c in enumerate(colliders):
        values = c.kernel[1]
        params[row, :values.size] = values
    return kinds, params


class ColliderBarrier:
    """The collider terms of one model's implicit solve, with their buffers (one row per
    particle and collider, allocated once)."""

    def __init__(self, model):
        self.model = model
        self.kinds, self.params = _kernels(model.colliders)
        c = model.contact
        self.dhat = float(c.tolerance)
        self.mu = float(c.friction)
        n = model.num_particles
        rows = n * len(model.colliders)
        g = float(np.linalg.norm(model.gravity))
        # 1/s^2: kappa / (m h^2), so that -kappa b'(REST_GAP) = h^2 m g
        self._load_per_mass = max(g, _G_MIN) / -terms.barrier_derivative(min(REST_GAP, 0.5 * self.dhat), self.dhat)
        self.kappa = np.zeros(n)
        self.active = np.zeros(rows, dtype=np.int64)
        self.active_collider = np.zeros(rows, dtype=np.int64)
        self.count = 0
        self.f_ends = np.zeros((rows, 4), dtype=np.int64)
        self.f_weights = np.zeros((rows, 4))
        self.f_normal = np.zeros((rows, 3))
        self.f_load = np.zeros(rows)
        self.n_friction = 0
        self.h_ends = np.zeros((2 * rows, 4), dtype=np.int64)
        self.h_weights = np.zeros((2 * rows, 4))
        self.h_blocks = np.zeros((2 * rows, 6))
        self.eps = 0.0
        self.h = 0.0
        self._x0 = None
        self._scratch = np.zeros((n, 3))
        self._bounds = np.zeros(n)

    def barrier_stiffness(self, h, fixed=None) -> np.ndarray:
        """kappa (kg): h^2 m_i g / -b'(REST_GAP), zero at pinned particles."""
        np.multiply(self.model.mass, self._load_per_mass * h * h, out=self.kappa)
        if fixed is not None:
            self.kappa[fixed] = 0.0
        return self.kappa

    # --- the step -----------------------------------------------------------------------
    def begin_step(self, x0, x, h, fixed=None):
        """Set up a step of h from x0: kappa, friction lagged at x0; returns Newton's start:
        each particle cut back on x0 -> x by CCD on its own (one that starts on or inside a
        surface put back just outside it first), so a single particle reaching the plane
        does not hold the rest of the body back at x0."""
        self.h = h
        self.eps = FRICTION_SMOOTHING_SPEED * h
        self._x0 = x0
        self.barrier_stiffness(h, fixed)
        start = self._outside(x0)
        self.relag(start, force=True)
        out = np.empty_like(x)
        d = x - start
        particle_bounds(self.kinds, self.params, start, d, CCD_FRACTION, self.kappa, self._bounds)
        clipped_step(start, d, 1.0, self._bounds, out)
        return out

    def _outside(self, x0):
        """x0 with every particle on or inside a collider moved out along the normal to
        REST_GAP / 10: the barrier is infinite on the surface (a scene may start there)."""
        start = x0
        lift = 0.1 * REST_GAP
        for collider in self.model.colliders:
            phi = collider.signed_distance(start, x0)
            inside = (phi < lift) & (self.kappa > 0.0)
            if inside.any():
                if start is x0:
                    start = x0.copy()
                idx = np.flatnonzero(inside)
                normal = collider.normals(start[idx])
                start[idx] = start[idx] + (lift - phi[idx])[:, None] * normal
        return start

    def aim(self, x, direction):
        """Each particle's CCD bound along direction, for ``trial``."""
        particle_bounds(self.kinds, self.params, x, direction, CCD_FRACTION, self.kappa, self._bounds)

    def trial(self, x, direction, alpha):
        """The line search's point alpha: x + alpha direction, each particle stopped at its
        own bound (``aim``), so that one particle pressed against a surface does not hold the
        whole step back to its own gap."""
        out = np.empty_like(x)
        clipped_step(x, direction, alpha, self._bounds, out)
        return out

    # --- E's terms ----------------------------------------------------------------------
    def add_energy(self, x, x0, grad) -> float:
        """Barrier and friction energy at x (kg m^2), their gradient added into grad; lists
        the pairs inside dhat for ``assemble``."""
        energy, self.count = barrier_energy(self.kinds, self.params, x, x0, self.dhat, self.kappa, grad, True,
                                            self.active, self.active_collider)
        if self.n_friction and np.isfinite(energy):
            energy += terms.friction_energy(x, x0, self.f_ends, self.f_weights, self.f_normal, self.f_load,
                                            self.n_friction, self.eps, grad, True)
        return energy

    def energy(self, x, x0) -> float:
        """Barrier and friction energy at x alone (the line search's trial points)."""
        energy, _ = barrier_energy(self.kinds, self.params, x, x0, self.dhat, self.kappa, self._scratch, False,
                                   self.active, self.active_collider)
        if self.n_friction and np.isfinite(energy):
            energy += terms.friction_energy(x, x0, self.f_ends, self.f_weights, self.f_normal, self.f_load,
                                            self.n_friction, self.eps, x, False)
        return energy

    def assemble(self, x, x0, diagonal):
        """The Hessian blocks (barrier pairs listed at the last ``add_energy``, then the
        friction pairs) as (ends, weights, blocks) views; their share goes into diagonal."""
        n, f = self.count, self.n_friction
        barrier_blocks(self.kinds, self.params, x, x0, self.dhat, self.kappa, self.active, self.active_collider,
                       n, self.h_ends, self.h_weights, self.h_blocks)
        if f:
            self.h_ends[n:n + f] = self.f_ends[:f]
            self.h_weights[n:n + f] = self.f_weights[:f]
            terms.friction_blocks(x, x0, self.f_ends, self.f_weights, self.f_normal, self.f_load, f, self.eps,
                                  self.h_blocks, n)
        terms.add_pair_diagonal(self.h_ends, self.h_weights, self.h_blocks, n + f, diagonal)
        return self.h_ends[:n + f], self.h_weights[:n + f], self.h_blocks[:n + f]

    # --- friction's lag -----------------------------------------------------------------
    def relag(self, x, force=False, change=0.1) -> bool:
        """Friction lagged at x (normals and loads of the pairs inside dhat there).  True where
        particles' loads more than doubled by over ``change`` of the total load (an impact:
        new contacts, or a load that the lag at the step's start did not see); a contact
        that goes on carrying about what it carried is lagged well enough from the start of
        its step, and a solve again for it would cost a solve a step at rest."""
        if self.mu <= 0.0:
            self.n_friction = 0
            return False
        f = self.n_friction
        before = None if force else np.bincount(self.f_ends[:f, 0], self.f_load[:f], minlength=self.kappa.size)
        self._scratch[:] = 0.0
        _, count = barrier_energy(self.kinds, self.params, x, self._x0, self.dhat, self.kappa, self._scratch, True,
                                  self.active, self.active_collider)
        lag_friction(self.kinds, self.params, x, self._x0, self.dhat, self.kappa, self.mu, self.active,
                     self.active_collider, count, self.f_ends, self.f_weights, self.f_normal, self.f_load)
        self.n_friction = count
        if force:
            return True
        after = np.bincount(self.f_ends[:count, 0], self.f_load[:count], minlength=self.kappa.size)
        grown = np.maximum(after - 2.0 * before, 0.0).sum()
        return float(grown) > change * max(float(after.sum()), 1e-300)

    # --- after the solve ----------------------------------------------------------------
    def normal_impulses(self, x):
        """Per listed pair at x: (particle, normal (P, 3), normal impulse per mass (m/s))."""
        self._scratch[:] = 0.0
        _, count = barrier_energy(self.kinds, self.params, x, self._x0, self.dhat, self.kappa, self._scratch, True,
                                  self.active, self.active_collider)
        idx = self.active[:count]
        normal = np.zeros((count, 3))
        push = np.zeros(count)
        for c, collider in enumerate(self.model.colliders):
            sel = self.active_collider[:count] == c
            if sel.any():
                normal[sel] = collider.normals(x[idx[sel]])
                # the barrier's gradient is h times the contact impulse: -kappa b' n / h
                push[sel] = np.einsum("ij,ij->i", -self._scratch[idx[sel]], normal[sel])
        return idx, normal, push / (self.h * self.model.mass[idx])

    def apply_restitution(self, x, v0, v) -> int:
        """Add each contact's rebound to its normal velocity (in place on v); returns the
        number of contacts (pairs inside dhat).

        The rebound is the shared law's outgoing speed for the approach the barrier stopped:
        min(v0 . n approach, the barrier's impulse per mass), so a particle the barrier only
        grazed gets none, and a resting one (approach ~ 0) none either.  The tangential
        velocity loses at most mu times the rebound (Coulomb on the rebound's impulse, as
        in the explicit methods' impacts).  It changes no position."""
        idx, normal, push = self.normal_impulses(x)
        if not idx.size:
            return 0
        c = self.model.contact
        approach = np.maximum(-np.einsum("ij,ij->i", v0[idx], normal), 0.0)
        stopped = np.minimum(approach, push)
        rebound = rebound_speeds(stopped, c.restitution, c.restitution_threshold)
        vi = v[idx]
        vn = np.einsum("ij,ij->i", vi, normal)
        tangential = vi - vn[:, None] * normal
        speed = np.linalg.norm(tangential, axis=1)
        keep = 1.0 - coulomb_fractions(speed, rebound, c.friction)
        # a particle near two colliders (bowl and sphere) takes each in turn
        np.add.at(v, idx, (keep - 1.0)[:, None] * tangential + rebound[:, None] * normal)
        return int(idx.size)
