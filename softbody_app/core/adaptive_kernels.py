"""Compiled loops of the embedded Runge-Kutta pairs (``core.adaptive``) on the flat state.

The state is y = (x, v) flattened to 6N numbers, positions first; a stage slope k_j is
(v_j, a_j) in the same layout.  Each loop is one pass over the 6N numbers, so a step costs
its force evaluations plus a few memory sweeps, with no temporary arrays.
"""
from __future__ import annotations

import math

from numba import njit


@njit(cache=True, nogil=True)
def stage_argument(y0, k, row, h, out, slope):
    """out = y0 + h sum_j row[j] k[j]; and slope[:3N] = out[3N:] (a stage's dx/dt is its v).

    y0, out: (6N,); k: (S, 6N) slopes; row: the tableau row, len(row) <= S; slope: the
    stage's own (6N,) slope row, whose velocity half (dv/dt) the caller fills afterwards.
    """
    n = y0.shape[0]
    half = n // 2
    stages = row.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(stages):
            acc += row[j] * k[j, i]
        out[i] = y0[i] + h * acc
    for i in range(half):
        slope[i] = out[half + i]


@njit(cache=True, nogil=True)
def error_norm(y0, y1, k, e, h, atol_x, atol_v, rtol):
    """Hairer's RMS norm of the error estimate h sum_j e[j] k[j] (dimensionless).

    Each component is scaled by atol_i + rtol max(|y0_i|, |y1_i|), atol_i = atol_x (m) for
    a position and atol_v (m/s) for a velocity; the step is accepted when this is <= 1.
    """
    n = y0.shape[0]
    half = n // 2
    stages = e.shape[0]
    total = 0.0
    for i in range(n):
        d = 0.0
        for j in range(stages):
            d += e[j] * k[j, i]
        d *= h
        a = y0[i] if y0[i] >= 0.0 else -y0[i]
        b = y1[i] if y1[i] >= 0.0 else -y1[i]
        scale = (atol_x if i < half else atol_v) + rtol * (a if a > b else b)
        r = d / scale
        total += r * r
    return math.sqrt(total / n)


@njit(cache=True, nogil=True)
def stiffness_ratio(k_last, k_prev, y_last, y_prev):
    """|k_last - k_prev| / |y_last - y_prev| (1/s): the local Lipschitz estimate of
    Hairer's stiffness test from two stages at the same time (c = 1); 0 when they agree."""
    num = 0.0
    den = 0.0
    for i in range(y_last.shape[0]):
        dk = k_last[i] - k_prev[i]
        dy = y_last[i] - y_prev[i]
        num += dk * dk
        den += dy * dy
    if den <= 0.0:
        return 0.0
    return math.sqrt(num / den)


@njit(cache=True, nogil=True)
def dense_value(y0, k, weights, h, out):
    """out = y0 + h sum_j weights[j] k[j]: a point of the continuous extension."""
    n = y0.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(weights.shape[0]):
            acc += weights[j] * k[j, i]
        out[i] = y0[i] + h * acc
