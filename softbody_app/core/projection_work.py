"""Moving particles back onto a surface without adding energy: the projection's work taken out.

An impact found at the end of a step moves the particle back onto the surface while its
neighbours stay where the step left them.  In the continuous motion the particle stopped at
the surface within the step and the springs to its neighbours compressed gradually, slowing
the neighbours: kinetic energy became spring energy.  The discrete step let the neighbours
keep their speed, so the move compresses the springs on top of it: with stiff springs the
impact ended with more energy than it arrived with.

``ProjectionWork.remove`` takes out of the velocities the energy the contact added (the
moves' spring and gravitational work plus the impulses' kinetic energy change), as far as the
step's total energy rose: a step whose dampers and impulses lost more is left alone.  It
gives the neighbours the impulse that compression would have: along the change of the spring
forces the move made, ``dv_i = lambda dF_i / m_i`` on every particle the move did not touch,
with ``lambda >= 0`` the smallest that takes that energy out of the kinetic energy.  The
impulses sum to the opposite of the force change on the moved particles, an impulse from the
surface.  The work is O(K depth^2) with a depth of O(|v| h), so the correction vanishes
with the step.  Where the neighbours' motion does not hold that much energy (they are not
moving into the compressed springs), the rest comes out of the moved particles' speed along
their move, and only then from scaling all velocities down; where even the whole kinetic
energy is less, the rest stays in.
"""
from __future__ import annotations

import math
import weakref

import numpy as np
from numba import njit



@njit(cache=True, nogil=True)
def _work_and_impulse(before, after, velocity_before, v, moved, offsets, incident, ends,
                      rest_length, stiffness, mass, gravity, change):
    """The contact's added energy dU (J): the moves' spring and gravitational work plus the
    impulses' kinetic energy change, over the ``moved`` particles (their state before the
    contact in ``before``, ``velocity_before``); and along the force change dF on the unmoved
    particles (written into ``change``, N) the rates b = sum v.dF (W) and a = sum |dF|^2 / m."""
    n = after.shape[0]
    work = 0.0
    for i in range(n):
        change[i, 0] = 0.0
        change[i, 1] = 0.0
        change[i, 2] = 0.0
    for i in range(n):
        if not moved[i]:
            continue
        work += 0.5 * mass[i] * (v[i, 0] ** 2 + v[i, 1] ** 2 + v[i, 2] ** 2 - velocity_before[i, 0] ** 2
                                 - velocity_before[i, 1] ** 2 - velocity_before[i, 2] ** 2)
        work -= mass[i] * ((after[i, 0] - before[i, 0]) * gravity[0]
                           + (after[i, 1] - before[i, 1]) * gravity[1]
                           + (after[i, 2] - before[i, 2]) * gravity[2])
        for e in range(offsets[i], offsets[i + 1]):
            s = incident[e]
            q = ends[s, 1] if ends[s, 0] == i else ends[s, 0]
            if moved[q] and q < i:
                continue  # both ends moved: counted once, from the lower index
            k = stiffness[s]
            r = rest_length[s]
            for sign in (-1.0, 1.0):
                x = before if sign < 0.0 else after
                xq = before if (moved[q] and sign < 0.0) else after
                d0 = x[i, 0] - xq[q, 0]
                d1 = x[i, 1] - xq[q, 1]
                d2 = x[i, 2] - xq[q, 2]
                length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                stretch = length - r
                work += sign * 0.5 * k * stretch * stretch
                if length > 0.0 and not moved[q]:
                    f = sign * k * stretch / length  # the force on q (toward i when stretched)
                    change[q, 0] += f * d0
                    change[q, 1] += f * d1
                    change[q, 2] += f * d2
    rate = 0.0
    size = 0.0
    for i in range(n):
        if moved[i]:
            continue
        rate += v[i, 0] * change[i, 0] + v[i, 1] * change[i, 1] + v[i, 2] * change[i, 2]
        size += (change[i, 0] ** 2 + change[i, 1] ** 2 + change[i, 2] ** 2) / mass[i]
    return work, rate, size


@njit(cache=True, nogil=True)
def _remove(v, mass, change, moved, before, after, work, rate, size):
    """Take ``work`` (J) out of the kinetic energy, in place on ``v``; returns the J removed.

    First the neighbours' impulse along the force change; what that cannot hold comes out
    of the moved particles' speed along their move (a particle lifted out of a surface while
    already leaving it climbs that far against gravity); the rest, rarely, out of every
    velocity in proportion."""
    if not work > 0.0:
        return 0.0
    removed = 0.0
    if rate < 0.0 and size > 0.0:
        # KE(lambda) = KE + lambda b + lambda^2 a / 2: the smallest lambda that removes dU,
        # or the one that removes the most (b^2 / 2a) when that is less than dU
        disc = rate * rate - 2.0 * size * work
        lam = (-rate - math.sqrt(disc)) / size if disc >= 0.0 else -rate / size
        removed = -(lam * rate + 0.5 * lam * lam * size)
        for i in range(v.shape[0]):
            if not moved[i]:
                f = lam / mass[i]
                v[i, 0] += f * change[i, 0]
                v[i, 1] += f * change[i, 1]
                v[i, 2] += f * change[i, 2]
    if work - removed > 1e-12 * work:
        along = 0.0  # kinetic energy (J) of the moved particles' speed along their move
        for i in range(v.shape[0]):
            if moved[i]:
                s = _along(v, before, after, i)
                if s > 0.0:
                    along += 0.5 * mass[i] * s * s
        if along > 0.0:
            scale = math.sqrt(max(0.0, 1.0 - (work - removed) / along))
            for i in range(v.shape[0]):
                if moved[i]:
                    s = _along(v, before, after, i)
                    if s > 0.0:
                        f = (scale - 1.0) * s / _distance(before, after, i)
                        v[i, 0] += f * (after[i, 0] - before[i, 0])
                        v[i, 1] += f * (after[i, 1] - before[i, 1])
                        v[i, 2] += f * (after[i, 2] - before[i, 2])
            removed += along * (1.0 - scale * scale)
    rest = work - removed
    if rest > 1e-12 * work:
        kinetic = 0.0
        for i in range(v.shape[0]):
            kinetic += 0.5 * mass[i] * (v[i, 0] ** 2 + v[i, 1] ** 2 + v[i, 2] ** 2)
        if kinetic > 0.0:
            scale = math.sqrt(max(0.0, 1.0 - rest / kinetic))
            for i in range(v.shape[0]):
                v[i, 0] *= scale
                v[i, 1] *= scale
                v[i, 2] *= scale
            removed += kinetic * (1.0 - scale * scale)
    return removed


@njit(cache=True, nogil=True)
def _total(x, v, mass, gravity, ends, rest_length, stiffness):
    """Kinetic + gravitational + spring energy (J) of a state (``energy.energies``' total)."""
    total = 0.0
    for i in range(x.shape[0]):
        total += mass[i] * (0.5 * (v[i, 0] ** 2 + v[i, 1] ** 2 + v[i, 2] ** 2)
                            - x[i, 0] * gravity[0] - x[i, 1] * gravity[1] - x[i, 2] * gravity[2])
    for s in range(ends.shape[0]):
        a = ends[s, 0]
        b = ends[s, 1]
        d0 = x[a, 0] - x[b, 0]
        d1 = x[a, 1] - x[b, 1]
        d2 = x[a, 2] - x[b, 2]
        stretch = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - rest_length[s]
        total += 0.5 * stiffness[s] * stretch * stretch
    return total


@njit(inline="always")
def _distance(before, after, i):
    d0 = after[i, 0] - before[i, 0]
    d1 = after[i, 1] - before[i, 1]
    d2 = after[i, 2] - before[i, 2]
    return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@njit(inline="always")
def _along(v, before, after, i):
    """Particle i's speed (m/s) along its move before -> after."""
    d = _distance(before, after, i)
    if not d > 0.0:
        return 0.0
    return (v[i, 0] * (after[i, 0] - before[i, 0]) + v[i, 1] * (after[i, 1] - before[i, 1])
            + v[i, 2] * (after[i, 2] - before[i, 2])) / d


class ProjectionWork:
    """Buffers for one model, allocated once: the impact loops record each particle they move
    (``buffers``), and ``remove`` then takes the energy those moves and impulses added out
    of the velocities."""

    def __init__(self, model):
        self.model = model
        self.gravity = np.asarray(model.gravity, dtype=float)
        self._allocate(0)

    def _allocate(self, n):
        self.before = np.zeros((n, 3))
        self.velocity_before = np.zeros((n, 3))
        self.moved = np.zeros(n, dtype=np.bool_)
        self.change = np.zeros((n, 3))
        # each particle's incident springs, in spring order: i's are spring[offsets[i]:offsets[i + 1]]
        flat = np.ascontiguousarray(self.model.spring_ends).reshape(-1)
        self.incident = (np.argsort(flat, kind="stable") // 2).astype(np.int64)
        self.offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(flat, minlength=n), out=self.offsets[1:])

    def buffers(self, x):
        """(before, velocity_before, moved) for the impact loops, sized for positions ``x``."""
        if self.before.shape != x.shape:
            self._allocate(x.shape[0])  # once per model: its particle count is fixed
        return self.before, self.velocity_before, self.moved

    def remove(self, x0, v0, x, v) -> float:
        """Make the recorded moves and impulses add no energy to the step, in place on ``v`` (m/s).

        Their kinetic energy change plus the moves' spring and gravitational work is the energy
        the contact added; the part of it by which the step's total energy (from ``x0``, ``v0``
        at its start) rose is taken out of ``v``.  A step whose dampers and impulses already
        lost more keeps its velocities: the integrator's own step is not corrected.  Returns
        the J taken.
        """
        m = self.model
        work, rate, size = _work_and_impulse(self.before, x, self.velocity_before, v, self.moved,
                                             self.offsets, self.incident, m.spring_ends, m.rest_length,
                                             m.spring_stiffness, m.mass, self.gravity, self.change)
        if not work > 0.0:
            return 0.0
        rise = (_total(x, v, m.mass, self.gravity, m.spring_ends, m.rest_length, m.spring_stiffness)
                - _total(x0, v0, m.mass, self.gravity, m.spring_ends, m.rest_length, m.spring_stiffness))
        return float(_remove(v, m.mass, self.change, self.moved, self.before, x, min(work, rise),
                             rate, size))


_BUFFERS = weakref.WeakKeyDictionary()


def for_model(model) -> ProjectionWork:
    """The model's ``ProjectionWork`` (built on first use, dropped with the model)."""
    work = _BUFFERS.get(model)
    if work is None:
        work = _BUFFERS[model] = ProjectionWork(model)
    return work
