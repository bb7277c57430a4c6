"""Value, gradient and Hessian of the backward Euler incremental potential.

Backward Euler, M (v - v0) = h f(x, v) with x = x0 + h v, is the stationarity
condition of

  E(x) = 1/2 |x - xhat|_M^2 + h^2 sum_s K (l - r)^2 / 2 + h/2 sum_s D (u0 . (dx_a - dx_b))^2

with xhat = x0 + h v0 + h^2 g (gravity folded into the inertia target) and dx = x - x0.
The damper term is the dissipation potential of the seed's damper with its direction
u0 frozen at the step start, which makes the step a minimisation that a line search
can safeguard.  At x = x0 one Newton step on E is exactly Baraff & Witkin's
linearised step (M - h df/dv - h^2 df/dx) dv = h (f0 + h df/dx v0).

The spring Hessian block is K [u u^T + (1 - r/l)(I - u u^T)]; for a compressed spring
(l < r) the transverse part is negative and can make the matrix indefinite.  Clamped
at zero it gives a symmetric positive definite matrix; the exact block gives Newton
its quadratic convergence.  The solver uses the exact one, stopping CG where it meets
negative curvature, and the clamped one only where CG meets it at once (see
``implicit_euler`` and docs/implicit-solver.md).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .spring_forces import add_to_ends, spring_vector


@njit(cache=True, nogil=True)
def spring_directions(x, ends, out):
    """Unit vectors (S, 3) from end b to end a (zero for coincident ends)."""
    for s in range(ends.shape[0]):
        dx, dy, dz, _length, inv = spring_vector(x, ends[s, 0], ends[s, 1])
        out[s, 0] = dx * inv
        out[s, 1] = dy * inv
        out[s, 2] = dz * inv


@njit(cache=True, nogil=True)
def potential_and_gradient(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h, grad):
    """E(x) (J s^2 / kg scale: kg m^2) and, in ``grad`` (N, 3), its gradient."""
    energy = 0.0
    for i in range(x.shape[0]):
        for c in range(3):
            d = x[i, c] - xhat[i, c]
            energy += 0.5 * mass[i] * d * d
            grad[i, c] = mass[i] * d
    h2 = h * h
    for s in range(ends.shape[0]):
        a = ends[s, 0]
        b = ends[s, 1]
        dx, dy, dz, length, inv = spring_vector(x, a, b)
        stretch = length - rest_length[s]
        energy += 0.5 * h2 * stiffness[s] * stretch * stretch
        ks = h2 * stiffness[s] * stretch * inv
        # damper: relative displacement over the step along the frozen direction
        closing = ((x[a, 0] - x0[a, 0] - x[b, 0] + x0[b, 0]) * u0[s, 0]
                   + (x[a, 1] - x0[a, 1] - x[b, 1] + x0[b, 1]) * u0[s, 1]
                   + (x[a, 2] - x0[a, 2] - x[b, 2] + x0[b, 2]) * u0[s, 2])
        energy += 0.5 * h * damping[s] * closing * closing
        kd = h * damping[s] * closing
        gx = ks * dx + kd * u0[s, 0]
        gy = ks * dy + kd * u0[s, 1]
        gz = ks * dz + kd * u0[s, 2]
        add_to_ends(grad, a, b, gx, gy, gz)
    return energy


@njit(cache=True, nogil=True)
def potential(x, x0, xhat, mass, ends, rest_length, stiffness, damping, u0, h):
    """E(x) alone, for the line search."""
    energy = 0.0
    for i in range(x.shape[0]):
        for c in range(3):
            d = x[i, c] - xhat[i, c]
            energy += 0.5 * mass[i] * d * d
    for s in range(ends.shape[0]):
        a = ends[s, 0]
        b = ends[s, 1]
        stretch = spring_vector(x, a, b)[3] - rest_length[s]
        closing = ((x[a, 0] - x0[a, 0] - x[b, 0] + x0[b, 0]) * u0[s, 0]
                   + (x[a, 1] - x0[a, 1] - x[b, 1] + x0[b, 1]) * u0[s, 1]
                   + (x[a, 2] - x0[a, 2] - x[b, 2] + x0[b, 2]) * u0[s, 2])
        energy += 0.5 * h * h * stiffness[s] * stretch * stretch + 0.5 * h * damping[s] * closing * closing
    return energy


@njit(cache=True, nogil=True)
def spring_hessian_blocks(x, mass, ends, rest_length, stiffness, damping, u0, h, clamp, blocks, diagonal):
    """The Hessian of E as per-spring blocks: H = M + sum_s G_s^T H_s G_s.

    G_s maps positions to the spring's relative displacement x_a - x_b, so spring s
    adds H_s to blocks (a, a) and (b, b) and -H_s to (a, b) and (b, a).  Writes the six
    distinct entries (00, 01, 02, 11, 12, 22) of each symmetric H_s into ``blocks``
    (S, 6) and of each particle's diagonal block m_i I + sum H_s into ``diagonal``
    (N, 6), which the preconditioner inverts.  Stored this way the matrix takes 6
    numbers per spring instead of a sparse matrix's 2 x 9, and its product reads each
    once (``pcg.hessian_product``).

    With ``clamp`` the transverse spring term is clamped at zero (positive definite);
    without it the exact Hessian is written.  ``diagonal`` always takes the clamped
    term: the preconditioner must be positive definite even where the exact Hessian is
    not, or CG's preconditioned residual norm r . P^-1 r can vanish or turn negative
    and stop it after an iteration or two with no progress.
    """
    for i in range(mass.shape[0]):
        diagonal[i, 0] = mass[i]
        diagonal[i, 1] = 0.0
        diagonal[i, 2] = 0.0
        diagonal[i, 3] = mass[i]
        diagonal[i, 4] = 0.0
        diagonal[i, 5] = mass[i]
    h2 = h * h
    for s in range(ends.shape[0]):
        a = ends[s, 0]
        b = ends[s, 1]
        d0, d1, d2, length, inv = spring_vector(x, a, b)
        ux, uy, uz = d0 * inv, d1 * inv, d2 * inv
        transverse = 1.0 - rest_length[s] * inv if length > 0.0 else 0.0
        compressed = transverse < 0.0
        if clamp and compressed:
            transverse = 0.0
        ks = h2 * stiffness[s]
        kd = h * damping[s]
        # H_s = ks [u u^T + t (I - u u^T)] + kd w w^T = along u u^T + across I + kd w w^T
        along = ks * (1.0 - transverse)
        across = ks * transverse
        wx, wy, wz = u0[s, 0], u0[s, 1], u0[s, 2]
        h00 = along * ux * ux + kd * wx * wx + across
        h01 = along * ux * uy + kd * wx * wy
        h02 = along * ux * uz + kd * wx * wz
        h11 = along * uy * uy + kd * wy * wy + across
        h12 = along * uy * uz + kd * wy * wz
        h22 = along * uz * uz + kd * wz * wz + across
        blocks[s, 0] = h00
        blocks[s, 1] = h01
        blocks[s, 2] = h02
        blocks[s, 3] = h11
        blocks[s, 4] = h12
        blocks[s, 5] = h22
        if compressed and not clamp:
            # the preconditioner's share: the same block with the transverse term at zero
            h00 = ks * ux * ux + kd * wx * wx
            h01 = ks * ux * uy + kd * wx * wy
            h02 = ks * ux * uz + kd * wx * wz
            h11 = ks * uy * uy + kd * wy * wy
            h12 = ks * uy * uz + kd * wy * wz
            h22 = ks * uz * uz + kd * wz * wz
        for i in (a, b):
            diagonal[i, 0] += h00
            diagonal[i, 1] += h01
            diagonal[i, 2] += h02
            diagonal[i, 3] += h11
            diagonal[i, 4] += h12
            diagonal[i, 5] += h22
