"""Compiled loops of the embedded Runge-Kutta pairs (``core.adaptive``) on the flat state.

The state is y = (x, v) flattened to 6N numbers, positions first; a stage slope k_j is
(v_j, a_j) in the same layout.  Each loop is one pass over the 6N numbers, so a step costs
its force evaluations plus a few memory sweeps, with no temporary arrays.
"""
from __future__ import annotations

import math

from numba import njit


@njit(cache=True, nogil=True)
def accumulate(k, row, h, out):
    """out += h sum_j row[j] k[j]; one contiguous sweep per non-zero weight."""
    n = out.shape[0]
    for j in range(row.shape[0]):
        c = h * row[j]
        if c != 0.0:
            kj = k[j]
            for i in range(n):
                out[i] += c * kj[i]


@njit(cache=True, nogil=True)
def combine(y0, k, row, h, out):
    """out = y0 + h sum_j row[j] k[j]."""
    for i in range(y0.shape[0]):
        out[i] = y0[i]
    accumulate(k, row, h, out)


@njit(cache=True, nogil=True)
def stage_argument(y0, k, row, h, out, slope):
    """out = y0 + h sum_j row[j] k[j]; and slope[:3N] = out[3N:] (a stage's dx/dt is its v).

    y0, out: (6N,); k: (S, 6N) slopes; row: the tableau row, len(row) <= S; slope: the
    stage's own (6N,) slope row, whose velocity half (dv/dt) the caller fills afterwards.
    """
    combine(y0, k, row, h, out)
    half = y0.shape[0] // 2
    for i in range(half):
        slope[i] = out[half + i]


@njit(cache=True, nogil=True)
def sum_of_squares(d, y0, y1, atol_x, atol_v, rtol):
    """sum_i (d_i / sc_i)^2 with Hairer's scale sc_i = atol_i + rtol max(|y0_i|, |y1_i|),
    atol_i = atol_x (m) for a position and atol_v (m/s) for a velocity."""
    n = y0.shape[0]
    half = n // 2
    total = 0.0
    for i in range(n):
        a = abs(y0[i])
        b = abs(y1[i])
        scale = (atol_x if i < half else atol_v) + rtol * (a if a > b else b)
        r = d[i] / scale
        total += r * r
    return total


@njit(cache=True, nogil=True)
def scaled_rms(d, y0, y1, atol_x, atol_v, rtol):
    """Hairer's RMS norm of the error vector d (dimensionless, ``sum_of_squares``); a step
    is accepted when this is <= 1."""
    return math.sqrt(sum_of_squares(d, y0, y1, atol_x, atol_v, rtol) / y0.shape[0])


@njit(cache=True, nogil=True)
def error_norm(y0, y1, k, e, h, atol_x, atol_v, rtol, scratch):
    """``scaled_rms`` of the embedded estimate h sum_j e[j] k[j]; scratch: a (6N,) buffer."""
    for i in range(y0.shape[0]):
        scratch[i] = 0.0
    accumulate(k, e, h, scratch)
    return scaled_rms(scratch, y0, y1, atol_x, atol_v, rtol)


@njit(cache=True, nogil=True)
def stiffness_ratio(k_last, k_prev, y_last, y_prev):
    """|lambda| (1/s) of the mode that dominates the difference of two stages at the same time
    (c = 1), for Hairer's stiffness test: (|da| / |dx|)^(1/2), da and dx the accelerations'
    and positions' differences.  For a mode x ~ exp(lambda t), da = lambda^2 dx whatever the
    damping; the quotient of whole (x, v) vectors would mix m and m/s and read anything
    between |lambda| and |lambda|^2.  0 when the positions agree to 1e-10 of |x| (round-off)."""
    half = y_last.shape[0] // 2
    num = 0.0
    den = 0.0
    size = 0.0
    for i in range(half):
        da = k_last[half + i] - k_prev[half + i]
        dx = y_last[i] - y_prev[i]
        num += da * da
        den += dx * dx
        size += y_last[i] * y_last[i]
    if den <= 1e-20 * size or den == 0.0:
        return 0.0
    return math.sqrt(math.sqrt(num / den))


@njit(cache=True, nogil=True)
def dense_value(y0, k, weights, h, out):
    """out = y0 + h sum_j weights[j] k[j]: a point of the continuous extension."""
    combine(y0, k, weights, h, out)
