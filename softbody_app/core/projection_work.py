"""Moving particles back onto a surface without adding energy: the projection's work taken out.

An impact found at the end of a step moves the particle back onto the surface while its
neighbours stay where the step left them.  In the continuous motion the particle stopped at
the surface within the step and the springs to its neighbours compressed gradually, slowing
the neighbours: kinetic energy became spring energy.  The discrete step let the neighbours
keep their speed, so the move compresses the springs on top of it: with stiff springs the
impact ended with more energy than it arrived with.

``remove_projection_work`` gives the neighbours the impulse that compression would have:
along the change of the spring forces the move made, ``dv_i = lambda dF_i / m_i`` on every
particle the move did not touch, with ``lambda >= 0`` the smallest that takes the move's work
``dU`` (spring and gravitational energy) out of the kinetic energy.  The impulses sum to
the opposite of the force change on the moved particles, an impulse from the surface.  The
work is O(K depth^2) with a depth of O(|v| h), so the correction vanishes with the step.
Where the neighbours' motion does not hold that much energy (they are not moving into the
compressed springs), the rest comes out of the moved particles' speed along their move,
and only then, rarely, from scaling all velocities down.
"""
from __future__ import annotations

import math
import weakref

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _work_and_impulse(before, after, v, ends, rest_length, stiffness, mass, gravity, moved, change):
    """The move's work dU (J), and along the force change dF of the unmoved particles
    (written into ``change``, N) the rates b = sum v.dF (W) and a = sum |dF|^2 / m (N^2/kg)."""
    n = before.shape[0]
    work = 0.0
    for i in range(n):
        moved[i] = (after[i, 0] != before[i, 0] or after[i, 1] != before[i, 1]
                    or after[i, 2] != before[i, 2])
        if moved[i]:
            work -= mass[i] * ((after[i, 0] - before[i, 0]) * gravity[0]
                               + (after[i, 1] - before[i, 1]) * gravity[1]
                               + (after[i, 2] - before[i, 2]) * gravity[2])
        change[i, 0] = 0.0
        change[i, 1] = 0.0
        change[i, 2] = 0.0
    for s in range(ends.shape[0]):
        p = ends[s, 0]
        q = ends[s, 1]
        if not (moved[p] or moved[q]):
            continue
        k = stiffness[s]
        r = rest_length[s]
        for sign, x in ((-1.0, before), (1.0, after)):
            d0 = x[p, 0] - x[q, 0]
            d1 = x[p, 1] - x[q, 1]
            d2 = x[p, 2] - x[q, 2]
            length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            stretch = length - r
            work += sign * 0.5 * k * stretch * stretch
            if length > 0.0:
                f = -sign * k * stretch / length  # force on p (on q: minus it)
                if not moved[p]:
                    change[p, 0] += f * d0
                    change[p, 1] += f * d1
                    change[p, 2] += f * d2
                if not moved[q]:
                    change[q, 0] -= f * d0
                    change[q, 1] -= f * d1
                    change[q, 2] -= f * d2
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


@njit(cache=True, nogil=True)
def _kinetic_change(mass, before, after):
    """KE(after) - KE(before) (J) for velocities (m/s) before and after the impulses."""
    total = 0.0
    for i in range(before.shape[0]):
        total += 0.5 * mass[i] * (after[i, 0] ** 2 + after[i, 1] ** 2 + after[i, 2] ** 2
                                  - before[i, 0] ** 2 - before[i, 1] ** 2 - before[i, 2] ** 2)
    return total


class ProjectionWork:
    """Buffers for one model (allocated once); ``remove(before, after, v)`` takes the work of
    the move ``before -> after`` (m) out of the velocities ``v`` (m/s), in place.  ``before``
    is a positions buffer a caller may copy the positions into ahead of its move."""

    def __init__(self, model):
        self.model = model
        self.gravity = np.asarray(model.gravity, dtype=float)
        self._allocate(0)

    def _allocate(self, n):
        self.before = np.zeros((n, 3))
        self.velocity_before = np.zeros((n, 3))
        self.moved = np.zeros(n, dtype=np.bool_)
        self.change = np.zeros((n, 3))

    def keep(self, x, v) -> None:
        """Copy the positions (m) and velocities (m/s) ahead of the contact's moves and impulses."""
        if self.before.shape != x.shape:
            self._allocate(x.shape[0])  # once per model: its particle count is fixed
        np.copyto(self.before, x)
        np.copyto(self.velocity_before, v)

    def remove(self, x, v) -> float:
        """Make the contact's moves and impulses since ``keep`` add no energy, in place on ``v``.

        The impulses' change of kinetic energy plus the moves' spring and gravitational work
        is the energy the contact added; where it is positive it is taken out of ``v``.
        Returns the J taken out.
        """
        m = self.model
        work, rate, size = _work_and_impulse(self.before, x, v, m.spring_ends, m.rest_length,
                                             m.spring_stiffness, m.mass, self.gravity,
                                             self.moved, self.change)
        work += _kinetic_change(m.mass, self.velocity_before, v)
        return float(_remove(v, m.mass, self.change, self.moved, self.before, x, work, rate, size))


_BUFFERS = weakref.WeakKeyDictionary()


def for_model(model) -> ProjectionWork:
    """The model's ``ProjectionWork`` (built on first use, dropped with the model)."""
    work = _BUFFERS.get(model)
    if work is None:
        work = _BUFFERS[model] = ProjectionWork(model)
    return work
