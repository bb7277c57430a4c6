"""Spring and damper forces and the spring potential energy (the seed's formulas).

For spring s joining a and b, with d = x_a - x_b, l = |d|, u = d / l:
  spring on a:  -K (l - r) u             (energy  K (l - r)^2 / 2)
  damper on a:  -D ((v_a - v_b) . u) u
and b gets the opposite, so internal forces sum to zero.  Coincident ends (l = 0) have
no direction; they get u = 0 and hence no force rather than a NaN.

The loops are compiled with numba (approved for hot kernels, issue 6): a numpy version
with gathers and ``np.add.at`` costs well over 1 ms per evaluation on the default cube.
On several threads each thread scatters the springs of its own block of particles, each
particle taking its springs' terms in spring order (``parallel.SpringBlocks``), which gives
the serial scatter loop's bits exactly.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import parallel


@njit(inline="always")
def spring_vector(x, a, b):
    """d = x_a - x_b, its length l and 1/l (0 for coincident ends: no direction, no NaN)."""
    dx = x[a, 0] - x[b, 0]
    dy = x[a, 1] - x[b, 1]
    dz = x[a, 2] - x[b, 2]
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    inv = 1.0 / length if length > 0.0 else 0.0
    return dx, dy, dz, length, inv


@njit(inline="always")
def add_to_ends(out, a, b, f0, f1, f2):
    """out[a] += f, out[b] -= f: how a spring's pair of opposite contributions lands."""
    out[a, 0] += f0
    out[a, 1] += f1
    out[a, 2] += f2
    out[b, 0] -= f0
    out[b, 1] -= f1
    out[b, 2] -= f2


@njit(inline="always")
def _spring_force(x, v, ends, rest_length, stiffness, damping, s):
    """The force (N) of spring and damper s on its first end (the second takes minus it)."""
    a = ends[s, 0]
    b = ends[s, 1]
    dx, dy, dz, length, inv = spring_vector(x, a, b)
    ux = dx * inv
    uy = dy * inv
    uz = dz * inv
    closing = (v[a, 0] - v[b, 0]) * ux + (v[a, 1] - v[b, 1]) * uy + (v[a, 2] - v[b, 2]) * uz
    magnitude = -stiffness[s] * (length - rest_length[s]) - damping[s] * closing
    return magnitude * ux, magnitude * uy, magnitude * uz


@njit(inline="always")
def _take_from_second_end(x, v, ends, rest_length, stiffness, damping, incoming, first, last, force):
    """force[b] -= f for the incoming springs ``incoming[first:last]`` (only their second end
    is in this block)."""
    for e in range(first, last):
        s = incoming[e]
        f0, f1, f2 = _spring_force(x, v, ends, rest_length, stiffness, damping, s)
        b = ends[s, 1]
        force[b, 0] -= f0
        force[b, 1] -= f1
        force[b, 2] -= f2


@njit(inline="always")
def _own_springs(x, v, ends, rest_length, stiffness, damping, first, last, lo, hi, check, force):
    """Scatter springs [first, last) of a block of particles [lo, hi); with ``check``, only
    to the second ends in the block (without, all of them are)."""
    for s in range(first, last):
        f0, f1, f2 = _spring_force(x, v, ends, rest_length, stiffness, damping, s)
        a = ends[s, 0]
        b = ends[s, 1]
        force[a, 0] += f0
        force[a, 1] += f1
        force[a, 2] += f2
        if not check or lo <= b < hi:
            force[b, 0] -= f0
            force[b, 1] -= f1
            force[b, 2] -= f2


@njit(inline="always")
def _block_forces(k, x, v, ends, rest_length, stiffness, damping, particles, springs, inside, incoming, inbound,
                  later, force):
    """Block k's rows of ``force``: zeroed, then its springs' terms in spring order."""
    lo = particles[k]
    hi = particles[k + 1]
    for i in range(np.uint64(lo), np.uint64(hi)):
        force[i, 0] = 0.0
        force[i, 1] = 0.0
        force[i, 2] = 0.0
    _take_from_second_end(x, v, ends, rest_length, stiffness, damping, incoming, np.uint64(inbound[k]),
                          np.uint64(later[k]), force)
    _own_springs(x, v, ends, rest_length, stiffness, damping, np.uint64(springs[k]), np.uint64(inside[k]),
                 lo, hi, False, force)
    _own_springs(x, v, ends, rest_length, stiffness, damping, np.uint64(inside[k]),
                 np.uint64(springs[k + 1]), lo, hi, True, force)
    _take_from_second_end(x, v, ends, rest_length, stiffness, damping, incoming, np.uint64(later[k]),
                          np.uint64(inbound[k + 1]), force)


@njit(cache=True, nogil=True, parallel=True)
def spring_forces_blocked(x, v, ends, rest_length, stiffness, damping, particles, springs, inside, incoming,
                          inbound, later, force):
    """``force`` (N, 3) = every spring's and damper's force (N), overwritten, one block of
    particles per thread (``parallel.SpringBlocks``): the serial scatter's bits.

    Indices are unsigned so that no negative-index wrap-around is computed per spring."""
    for k in prange(particles.shape[0] - 1):
        _block_forces(k, x, v, ends, rest_length, stiffness, damping, particles, springs, inside, incoming,
                      inbound, later, force)


@njit(cache=True, nogil=True, parallel=True)
def spring_accelerations_blocked(x, v, ends, rest_length, stiffness, damping, particles, springs, inside,
                                 incoming, inbound, later, inv_mass, gravity, force, accel):
    """``spring_forces_blocked`` and then, in the same pass, ``accel`` = force / m + g (m/s^2;
    ``inv_mass`` (N, 1), ``gravity`` (3,)): a block's rows are final when its springs are
    done, so the accelerations need no second pass over the threads."""
    for k in prange(particles.shape[0] - 1):
        _block_forces(k, x, v, ends, rest_length, stiffness, damping, particles, springs, inside, incoming,
                      inbound, later, force)
        for i in range(np.uint64(particles[k]), np.uint64(particles[k + 1])):
            for c in range(3):
                accel[i, c] = force[i, c] * inv_mass[i, 0] + gravity[c]


@njit(cache=True, nogil=True)
def add_spring_forces(x, v, ends, rest_length, stiffness, damping, force):
    """Add every spring's and damper's force (N) to ``force`` (N, 3) in place."""
    for s in range(ends.shape[0]):
        fx, fy, fz = _spring_force(x, v, ends, rest_length, stiffness, damping, s)
        add_to_ends(force, ends[s, 0], ends[s, 1], fx, fy, fz)


@njit(cache=True, nogil=True)
def spring_energy(x, ends, rest_length, stiffness):
    """Spring potential energy (J): sum of K (l - r)^2 / 2."""
    total = 0.0
    for s in range(ends.shape[0]):
        length = spring_vector(x, ends[s, 0], ends[s, 1])[3]
        stretch = length - rest_length[s]
        total += 0.5 * stiffness[s] * stretch * stretch
    return total


def internal_forces(model, x, v, out=None):
    """Spring plus damper forces (N, 3) in N on every particle (on ``parallel``'s threads)."""
    if out is None:
        out = np.zeros_like(x)
    if parallel.threaded():
        plan = parallel.spring_blocks(model.spring_ends, model.num_particles)
        spring_forces_blocked(x, v, model.spring_ends, model.rest_length, model.spring_stiffness,
                              model.spring_damping, *plan.arrays(), out)
        return out
    out[:] = 0.0
    add_spring_forces(x, v, model.spring_ends, model.rest_length,
                      model.spring_stiffness, model.spring_damping, out)
    return out


def internal_accelerations(model, x, v, inv_mass, force, accel):
    """``accel`` = internal forces / m + g (m/s^2), with the forces (N) in ``force``, both
    (N, 3) and overwritten; on one thread, numpy's f / m + g after the serial scatter."""
    if parallel.threaded():
        plan = parallel.spring_blocks(model.spring_ends, model.num_particles)
        spring_accelerations_blocked(x, v, model.spring_ends, model.rest_length, model.spring_stiffness,
                                     model.spring_damping, *plan.arrays(), inv_mass, model.gravity, force, accel)
        return accel
    internal_forces(model, x, v, out=force)
    np.multiply(force, inv_mass, out=accel)
    accel += model.gravity
    return accel
