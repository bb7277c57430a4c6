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
its quadratic convergence.  The solver uses the exact one while CG finds positive
curvature and the clamped one otherwise (see ``implicit_euler``).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .spring_forces import spring_vector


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
        grad[a, 0] += gx
        grad[a, 1] += gy
        grad[a, 2] += gz
        grad[b, 0] -= gx
        grad[b, 1] -= gy
        grad[b, 2] -= gz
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
def assemble_hessian(x, mass, ends, rest_length, stiffness, damping, u0, h, clamp,
                     diag_slot, ab_slot, ba_slot, data):
    """Write the Hessian of E into the BSR block values ``data`` (blocks, 3, 3).

    With ``clamp`` the transverse spring term is clamped at zero (positive definite);
    without it the exact Hessian is written (for checking against finite differences).
    """
    # every off-diagonal block belongs to exactly one spring and is assigned below;
    # only the diagonal blocks accumulate
    for i in range(mass.shape[0]):
        k = diag_slot[i]
        for p in range(3):
            for q in range(3):
                data[k, p, q] = mass[i] if p == q else 0.0
    h2 = h * h
    for s in range(ends.shape[0]):
        a = ends[s, 0]
        b = ends[s, 1]
        d0, d1, d2, length, inv = spring_vector(x, a, b)
        u0x, u0y, u0z = d0 * inv, d1 * inv, d2 * inv
        transverse = 1.0 - rest_length[s] * inv if length > 0.0 else 0.0
        if clamp and transverse < 0.0:
            transverse = 0.0
        ks = h2 * stiffness[s]
        kd = h * damping[s]
        # H_s = ks [u u^T + t (I - u u^T)] + kd w w^T = along u u^T + across I + kd w w^T
        along = ks * (1.0 - transverse)
        across = ks * transverse
        wx, wy, wz = u0[s, 0], u0[s, 1], u0[s, 2]
        h00 = along * u0x * u0x + kd * wx * wx + across
        h11 = along * u0y * u0y + kd * wy * wy + across
        h22 = along * u0z * u0z + kd * wz * wz + across
        h01 = along * u0x * u0y + kd * wx * wy
        h02 = along * u0x * u0z + kd * wx * wz
        h12 = along * u0y * u0z + kd * wy * wz
        _add_block(data, diag_slot[a], h00, h01, h02, h11, h12, h22)
        _add_block(data, diag_slot[b], h00, h01, h02, h11, h12, h22)
        _set_block(data, ab_slot[s], -h00, -h01, -h02, -h11, -h12, -h22)
        _set_block(data, ba_slot[s], -h00, -h01, -h02, -h11, -h12, -h22)


@njit(inline="always")
def _add_block(data, k, h00, h01, h02, h11, h12, h22):
    data[k, 0, 0] += h00
    data[k, 0, 1] += h01
    data[k, 0, 2] += h02
    data[k, 1, 0] += h01
    data[k, 1, 1] += h11
    data[k, 1, 2] += h12
    data[k, 2, 0] += h02
    data[k, 2, 1] += h12
    data[k, 2, 2] += h22


@njit(inline="always")
def _set_block(data, k, h00, h01, h02, h11, h12, h22):
    data[k, 0, 0] = h00
    data[k, 0, 1] = h01
    data[k, 0, 2] = h02
    data[k, 1, 0] = h01
    data[k, 1, 1] = h11
    data[k, 1, 2] = h12
    data[k, 2, 0] = h02
    data[k, 2, 1] = h12
    data[k, 2, 2] = h22
