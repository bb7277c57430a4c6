"""Collider contact on the drawn surface of sphere and mesh bodies, mapped onto their lattice.

A sphere or mesh body is drawn by a surface whose vertices are trilinear combinations of
lattice particles, ``x_v = sum_k w_k x_{c_k}`` (``embedding``); the lattice particles lie up
to a cell inside it.  Here those vertices are collision points: each is tested against the
colliders, and whatever contact does to a vertex is done to its particles through the same
weights (the transpose map, as SOFA maps a collision model onto its mechanical nodes):

* a force (or impulse) ``F`` on vertex v gives particle ``c_k`` the force ``w_k F``: the
  total force, and the moment about any point of an affine motion, are the vertex's;
* the vertex then accelerates by ``F sum_k w_k^2 / m_{c_k}``, so its effective mass is
  ``m_v = 1 / sum_k w_k^2 / m_{c_k}``; a velocity change ``dv`` of the vertex costs the
  impulse ``m_v dv``, which changes the kinetic energy by exactly what a particle of mass
  ``m_v`` at the vertex would see.  A position change ``dx`` of the vertex is spread the
  same way, ``dx_{c_k} = w_k m_v dx / m_{c_k}``, the least mass-weighted move that moves the
  vertex by ``dx``.

For the explicit methods two parts, mirroring the particle contact of ``contact``:

* ``constrain`` (every stage of the explicit methods): a vertex touching a collider and not
  leaving it gets the force that removes the inward part of its acceleration, with Coulomb
  friction up to the cone, as ``contact.constrain_accelerations`` does for a particle;
* ``resolve`` (the end of every step): a vertex that ends the step inside
  a collider gets the impulse of the contact law (``contact_law``: rebound of its start-of-
  step approach, Coulomb cap) and is lifted onto the surface; what energy the lift adds to
  the step is taken out of the velocities (``projection_work``).

Implicit Euler instead adds a contact spring per penetrating vertex to its incremental
potential (``SurfacePenalty``): ``c_v phi_v^2 / 2`` with ``c_v = PENALTY_RATIO m_v``, gradient
``c_v phi_v W^T n``, Hessian ``c_v (W n)(W n)^T`` handed to PCG as a pair of the vertex's 8
particles.  Its Coulomb friction acts after the solve on the vertices' velocities (``friction_kernel``,
capped by mu times the spring's impulse over the step); it has no restitution of its own (an
implicit step damps the stiff spring's rebound).

Neighbouring vertices share particles, so the explicit parts run Gauss-Seidel sweeps over
the vertices (each reads the particles as the vertices before it left them), a few at most,
in alternating order so that no vertex always takes the push first; touching
vertices are few, and a vertex that needs nothing costs one distance evaluation.

Bodies without a drawn surface (cubes, boxes) have no collision vertices: their contact is
the particle contact alone.  The particle contact still runs on every body: a lattice
particle that reaches a collider (a mesh whose fill pokes out of its surface) is held too.
"""
from __future__ import annotations

import math
import weakref

import numpy as np
from numba import njit

from . import projection_work
from .body_contact_terms import add_pair_diagonal
from .collider_barrier import _kernels as collider_kernels
from .collider_geometry import geometry as _geometry
from .contact_law import coulomb_tangential, normal_velocity_after

#: m: a vertex this close to a collider is touching it (round-off of the step-end lift)
TOUCH_DISTANCE = 1e-9
#: Gauss-Seidel sweeps over the vertices: shared particles couple neighbouring vertices
SWEEPS = 4


@njit(inline="always")
def _vertex(cells, weights, x, j, out):
    """Vertex j's position (or velocity) from the particles' rows ``x``, into ``out[0]``."""
    out[0, 0] = 0.0
    out[0, 1] = 0.0
    out[0, 2] = 0.0
    for k in range(cells.shape[1]):
        w = weights[j, k]
        c = cells[j, k]
        out[0, 0] += w * x[c, 0]
        out[0, 1] += w * x[c, 1]
        out[0, 2] += w * x[c, 2]


@njit(inline="always")
def _spread(cells, weights, inv_mass, effective_mass, j, d0, d1, d2, y):
    """Add vertex j's change (d0, d1, d2) to the particles' rows ``y`` by the weights, mass
    weighted: ``y_{c_k} += w_k m_v d / m_{c_k}``, so that the vertex's row changes by d."""
    scale = effective_mass[j]
    for k in range(cells.shape[1]):
        c = cells[j, k]
        f = weights[j, k] * inv_mass[c] * scale
        y[c, 0] += f * d0
        y[c, 1] += f * d1
        y[c, 2] += f * d2


@njit(cache=True, nogil=True)
def constrain_kernel(kind, p, cells, weights, inv_mass, effective_mass, x, v, a, x0, dt, mu, touch,
                     sweeps, xv, x0v, vv, av, backward):
    """Add the contact forces per mass of the touching vertices to ``a`` (m/s^2), in place.
    Returns the vertices that touched in the first sweep."""
    inv_dt = 1.0 / dt
    leaving = touch * inv_dt
    touching = 0
    last = cells.shape[0] - 1
    for sweep in range(sweeps):
        pushed = False
        for jj in range(cells.shape[0]):
            j = last - jj if (sweep % 2 == 1) != backward else jj
            _vertex(cells, weights, x, j, xv)
            _vertex(cells, weights, x0, j, x0v)
            phi, n0, n1, n2 = _geometry(kind, p, xv, x0v, 0)
            if not phi <= touch:
                continue
            _vertex(cells, weights, v, j, vv)
            vn = vv[0, 0] * n0 + vv[0, 1] * n1 + vv[0, 2] * n2
            if vn > leaving:
                continue
            if sweep == 0:
                touching += 1
            _vertex(cells, weights, a, j, av)
            an = av[0, 0] * n0 + av[0, 1] * n1 + av[0, 2] * n2
            push = max(-an, 0.0)
            if sweep > 0 and not push > 0.0:
                continue  # held by the sweeps before: nothing to add, friction included
            s0 = -(vv[0, 0] - vn * n0) * inv_dt - (av[0, 0] - an * n0)
            s1 = -(vv[0, 1] - vn * n1) * inv_dt - (av[0, 1] - an * n1)
            s2 = -(vv[0, 2] - vn * n2) * inv_dt - (av[0, 2] - an * n2)
            scale = coulomb_tangential(math.sqrt(s0 * s0 + s1 * s1 + s2 * s2), push, mu)
            if push > 0.0:
                pushed = True
            _spread(cells, weights, inv_mass, effective_mass, j,
                    push * n0 + scale * s0, push * n1 + scale * s1, push * n2 + scale * s2, a)
        if not pushed:
            break
    return touching


@njit(cache=True, nogil=True)
def impacts_kernel(kind, p, cells, weights, inv_mass, effective_mass, x0, v0, x, v, dt, restitution,
                   mu, threshold, sweeps, before, velocity_before, moved, xv, x0v, vv, backward):
    """Resolve the vertices that end the step inside the collider, in place on the particles'
    ``x`` and ``v``; each particle moved gets its state before the first move recorded in
    ``before``, ``velocity_before`` and is marked in ``moved``.  Returns the vertices resolved
    in the first sweep."""
    count = 0
    last = cells.shape[0] - 1
    for sweep in range(sweeps):
        inside = False
        for jj in range(cells.shape[0]):
            # alternate the order, so that no vertex is always the one to take the push
            j = last - jj if (sweep % 2 == 1) != backward else jj
            _vertex(cells, weights, x, j, xv)
            _vertex(cells, weights, x0, j, x0v)
            phi, n0, n1, n2 = _geometry(kind, p, xv, x0v, 0)
            if not phi < 0.0:
                continue
            inside = True
            if sweep == 0:
                count += 1
            for k in range(cells.shape[1]):
                c = cells[j, k]
                if not moved[c]:
                    moved[c] = True
                    for d in range(3):
                        before[c, d] = x[c, d]
                        velocity_before[c, d] = v[c, d]
            _vertex(cells, weights, v0, j, vv)
            approach = vv[0, 0] * n0 + vv[0, 1] * n1 + vv[0, 2] * n2
            _vertex(cells, weights, v, j, vv)
            vn = vv[0, 0] * n0 + vv[0, 1] * n1 + vv[0, 2] * n2
            vn_new = normal_velocity_after(vn, max(-approach, 0.0), restitution, threshold)
            t0 = vv[0, 0] - vn * n0
            t1 = vv[0, 1] - vn * n1
            t2 = vv[0, 2] - vn * n2
            keep = 1.0 - coulomb_tangential(math.sqrt(t0 * t0 + t1 * t1 + t2 * t2), vn_new - vn, mu)
            _spread(cells, weights, inv_mass, effective_mass, j, (keep - 1.0) * t0 + (vn_new - vn) * n0,
                    (keep - 1.0) * t1 + (vn_new - vn) * n1, (keep - 1.0) * t2 + (vn_new - vn) * n2, v)
            # the tangential velocity change moves the vertex over the step; the normal
            # position is only lifted onto the surface
            lag = dt * (keep - 1.0)
            _spread(cells, weights, inv_mass, effective_mass, j, lag * t0, lag * t1, lag * t2, x)
            _vertex(cells, weights, x, j, xv)
            depth, m0, m1, m2 = _geometry(kind, p, xv, x0v, 0)
            if depth < 0.0:
                _spread(cells, weights, inv_mass, effective_mass, j, -depth * m0, -depth * m1,
                        -depth * m2, x)
        if not inside:
            break
    return count


class SurfaceContact:
    """The collision vertices of a model's drawn surfaces: their cells (V, 8) of global
    particle ids, trilinear weights (V, 8) and effective masses (V,) kg, built once."""

    def __init__(self, model):
        embeddings = [b.embedding for b in model.bodies if b.embedding is not None]
        self.model = model
        self.cells = np.ascontiguousarray(np.concatenate([e.cells for e in embeddings]), dtype=np.int64)
        self.weights = np.ascontiguousarray(np.concatenate([e.weights for e in embeddings]), dtype=float)
        self.inv_mass = 1.0 / np.asarray(model.mass, dtype=float)
        # 1 / m_v = sum_k w_k^2 / m_{c_k}
        self.effective_mass = 1.0 / np.einsum("vk,vk->v", self.weights ** 2, self.inv_mass[self.cells])
        self._xv = np.zeros((1, 3))
        self._x0v = np.zeros((1, 3))
        self._vv = np.zeros((1, 3))
        self._av = np.zeros((1, 3))
        self._backward = False  # sweep order of the next step, alternating

    @property
    def num_vertices(self) -> int:
        return self.cells.shape[0]

    def positions(self, x) -> np.ndarray:
        """(V, 3) m: the collision vertices for particle positions x (N, 3)."""
        return np.einsum("vk,vkd->vd", self.weights, np.asarray(x)[self.cells])

    def constrain(self, x, v, a, x0, dt) -> int:
        """Add the touching vertices' contact forces per mass to ``a`` (m/s^2) in place, for a
        stage at x, v (``x0`` the step's start, for the bowl's reach); returns how many touched."""
        m = self.model
        touching = 0
        for collider in m.colliders:
            kind, parameters = collider.kernel
            touching += constrain_kernel(kind, parameters, self.cells, self.weights, self.inv_mass,
                                         self.effective_mass, x, v, a, x0, dt, m.contact.friction,
                                         TOUCH_DISTANCE, SWEEPS, self._xv, self._x0v, self._vv, self._av, self._backward)
        return touching

    def resolve(self, x0, v0, x, v, dt) -> int:
        """Impacts of the vertices at the end of a step, in place on the end-of-step ``x``, ``v``
        (``x0``, ``v0`` its start); returns how many vertices were inside."""
        m = self.model
        c = m.contact
        work = projection_work.for_model(m)
        before, velocity_before, moved = work.buffers(x)
        moved[:] = False
        count = 0
        for collider in m.colliders:
            kind, parameters = collider.kernel
            count += impacts_kernel(kind, parameters, self.cells, self.weights, self.inv_mass,
                                    self.effective_mass, x0, v0, x, v, dt, c.restitution, c.friction,
                                    c.restitution_threshold, SWEEPS, before, velocity_before, moved,
                                    self._xv, self._x0v, self._vv, self._backward)
        self._backward = not self._backward
        if count:
            work.remove(x0, v0, x, v)
        return count

    def deepest(self, x) -> float:
        """Deepest penetration (m) of any collision vertex into any collider, 0 if none."""
        points = self.positions(x)
        return max([0.0] + [float(-np.min(col.signed_distance(points))) for col in self.model.colliders])


_CACHE = weakref.WeakKeyDictionary()


def has_drawn_surface(model) -> bool:
    """Whether any body of the model carries a drawn surface and there is a collider to meet."""
    return bool(model.colliders) and any(b.embedding is not None for b in model.bodies)


def for_model(model) -> SurfaceContact | None:
    """The model's ``SurfaceContact`` (built on first use), or None where no body has a
    drawn surface or there is no collider."""
    if not has_drawn_surface(model):
        return None
    contact = _CACHE.get(model)
    if contact is None:
        contact = _CACHE[model] = SurfaceContact(model)
    return contact


# --- implicit Euler: the drawn vertices as a term of the incremental potential -------------

#: dimensionless: a penetrating vertex adds PENALTY_RATIO * m_v * phi^2 / 2 to implicit Euler's
#: incremental potential, a contact spring of h^2 k_v = PENALTY_RATIO m_v: stiff against the
#: vertex's inertia over a step (a vertex carrying F sinks F h^2 / (PENALTY_RATIO m_v)), and
#: within the range of stiffness ratios the Newton solve meets in springs
PENALTY_RATIO = 1000.0


@njit(cache=True, nogil=True)
def penalty_terms(kinds, params, cells, weights, coefficient, x, x0, grad, want_grad,
                  ends, pair_weights, blocks):
    """sum over penetrating vertices of c_v phi_v^2 / 2 (kg m^2); with ``want_grad`` adds its
    gradient c_v phi_v W^T n into grad and writes the Hessian pairs (ends (V, 8), weights,
    blocks c_v n n^T) of the penetrating vertices.  Returns (energy, pairs)."""
    energy = 0.0
    count = 0
    xv = np.empty((1, 3))
    x0v = np.empty((1, 3))
    for c in range(kinds.shape[0]):
        for j in range(cells.shape[0]):
            _vertex(cells, weights, x, j, xv)
            _vertex(cells, weights, x0, j, x0v)
            phi, n0, n1, n2 = _geometry(kinds[c], params[c], xv, x0v, 0)
            if not phi < 0.0:
                continue
            k = coefficient[j]
            energy += 0.5 * k * phi * phi
            if not want_grad:
                continue
            s = k * phi
            for m in range(cells.shape[1]):
                i = cells[j, m]
                w = weights[j, m]
                grad[i, 0] += w * s * n0
                grad[i, 1] += w * s * n1
                grad[i, 2] += w * s * n2
                ends[count, m] = i
                pair_weights[count, m] = w
            blocks[count, 0] = k * n0 * n0
            blocks[count, 1] = k * n0 * n1
            blocks[count, 2] = k * n0 * n2
            blocks[count, 3] = k * n1 * n1
            blocks[count, 4] = k * n1 * n2
            blocks[count, 5] = k * n2 * n2
            count += 1
    return energy, count


@njit(cache=True, nogil=True)
def friction_kernel(kind, p, cells, weights, inv_mass, effective_mass, ratio, x0, x, v, h, mu, sweeps,
                    xv, x0v, vv):
    """Coulomb friction of the contact springs after an implicit step, in place on ``v``: each
    penetrating vertex's tangential velocity loses at most mu times the spring's normal
    impulse over the step, ``c_v |phi| / h`` (per effective mass ``ratio |phi| / h``); it only
    takes kinetic energy out.  Returns the vertices that slid or stuck."""
    count = 0
    for sweep in range(sweeps):
        changed = False
        for j in range(cells.shape[0]):
            _vertex(cells, weights, x, j, xv)
            _vertex(cells, weights, x0, j, x0v)
            phi, n0, n1, n2 = _geometry(kind, p, xv, x0v, 0)
            if not phi < 0.0:
                continue
            _vertex(cells, weights, v, j, vv)
            vn = vv[0, 0] * n0 + vv[0, 1] * n1 + vv[0, 2] * n2
            t0 = vv[0, 0] - vn * n0
            t1 = vv[0, 1] - vn * n1
            t2 = vv[0, 2] - vn * n2
            speed = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
            if not speed > 0.0:
                continue
            if sweep == 0:
                count += 1
            keep = 1.0 - coulomb_tangential(speed, ratio * -phi / h, mu)
            if keep < 1.0:
                changed = True
                # velocities only: moving the positions back as well (as the explicit impacts
                # do) made the next solve's springs push the star's arms out again
                _spread(cells, weights, inv_mass, effective_mass, j, (keep - 1.0) * t0,
                        (keep - 1.0) * t1, (keep - 1.0) * t2, v)
        if not changed:
            break
    return count


class SurfacePenalty:
    """Implicit Euler's drawn-surface contact: the penetrating vertices' contact springs as a
    term of E, its gradient spread by W^T and its Hessian as pairs of the vertices' 8
    particles (``pcg.pair_product``), with buffers allocated once."""

    def __init__(self, model, contact: SurfaceContact):
        self.contact = contact
        self.kinds, self.params = collider_kernels(model.colliders)
        self.coefficient = PENALTY_RATIO * contact.effective_mass  # kg
        rows = contact.num_vertices * len(model.colliders)
        self.ends = np.zeros((rows, 8), dtype=np.int64)
        self.weights = np.zeros((rows, 8))
        self.blocks = np.zeros((rows, 6))
        self.count = 0
        self._scratch = np.zeros((model.num_particles, 3))

    def add_energy(self, x, x0, grad) -> float:
        c = self.contact
        energy, self.count = penalty_terms(self.kinds, self.params, c.cells, c.weights, self.coefficient,
                                           x, x0, grad, True, self.ends, self.weights, self.blocks)
        return energy

    def energy(self, x, x0) -> float:
        c = self.contact
        return penalty_terms(self.kinds, self.params, c.cells, c.weights, self.coefficient, x, x0,
                             self._scratch, False, self.ends, self.weights, self.blocks)[0]

    def apply_friction(self, x0, x, v, h) -> int:
        """Coulomb friction of the penetrating vertices' springs over a step of h from x0, in
        place on the step's end x, v (``friction_kernel``); returns how many vertices."""
        c = self.contact
        mu = c.model.contact.friction
        if not mu > 0.0:
            return 0
        count = 0
        for kind, p in zip(self.kinds, self.params):
            count += friction_kernel(int(kind), p, c.cells, c.weights, c.inv_mass, c.effective_mass,
                                     PENALTY_RATIO, x0, x, v, h, mu, SWEEPS, c._xv, c._x0v, c._vv)
        return count

    def pairs(self, diagonal):
        """The Hessian pairs listed at the last ``add_energy``; their share into ``diagonal``."""
        n = self.count
        add_pair_diagonal(self.ends, self.weights, self.blocks, n, diagonal)
        return self.ends[:n], self.weights[:n], self.blocks[:n]
