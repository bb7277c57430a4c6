"""Stable time steps predicted from the model's fastest linear mode.

Linearised about the rest pose, the body obeys y' = J y with
J = [[0, I], [-M^-1 K, -M^-1 C]], K the spring stiffness and C the damper matrix
(both sum_s k u u^T over the lattice).  An explicit method with stability function R
is stable while |R(h lambda)| <= 1 for J's eigenvalues lambda; the one of largest
modulus sets the limit: about 2/|lambda| for explicit Euler and midpoint and
2.785/|lambda| for RK4 when lambda is real and negative, as it is in the
damping-limited reference scene (lambda ~ -976 1/s).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import dop853_tableau

def runge_kutta_polynomial(rows):
    """R(z) = 1 + z b^T (I - z A)^-1 1 of an explicit tableau, as a polynomial:
    1 + sum_k b^T A^(k-1) 1 z^k.  rows: stage rows a_sj (j < s), the last one the weights b."""
    stages = len(rows) - 1
    a = np.zeros((stages, stages))
    for s, row in enumerate(rows[:stages]):
        a[s, :len(row)] = row
    b = np.zeros(stages)
    b[:len(rows[-1])] = rows[-1][:stages]
    coefficients, power = [1.0], np.ones(stages)
    for _ in range(stages):
        coefficients.append(float(b @ power))
        power = a @ power
    return np.polynomial.Polynomial(coefficients)


STABILITY_POLYNOMIALS = {
    "explicit-euler": lambda z: 1 + z,
    "midpoint": lambda z: 1 + z + z * z / 2,
    "rk4": lambda z: 1 + z + z * z / 2 + z ** 3 / 6 + z ** 4 / 24,
    # Dormand-Prince 5(4)'s fifth-order solution (seven stages): Hairer and Wanner, ODEs II, IV.2
    "dopri5": lambda z: 1 + z + z * z / 2 + z ** 3 / 6 + z ** 4 / 24 + z ** 5 / 120 + z ** 6 / 600,
    # DOP853's eighth-order solution: from its tableau (a degree-12 polynomial)
    "dop853": runge_kutta_polynomial(dop853_tableau.ROWS),
}


#: |h lambda| up to which ``stable_dt_limit`` searches (4 covers the others' regions)
STABILITY_REACH = {"dop853": 8.0}


def rest_matrices(model):
    """Sparse (3N, 3N) rest-pose stiffness K and damping C, in N/m and N s/m."""
    ends = model.spring_ends
    d = model.rest_positions[ends[:, 0]] - model.rest_positions[ends[:, 1]]
    u = d / np.linalg.norm(d, axis=1)[:, None]
    outer = u[:, :, None] * u[:, None, :]
    size = 3 * model.num_particles

    def assemble(coefficient):
        blocks = coefficient[:, None, None] * outer
        rows, cols, vals = [], [], []
        for p, q, sign in ((0, 0, 1.0), (1, 1, 1.0), (0, 1, -1.0), (1, 0, -1.0)):
            r = 3 * ends[:, p][:, None, None] + np.arange(3)[None, :, None]
            c = 3 * ends[:, q][:, None, None] + np.arange(3)[None, None, :]
            rows.append(np.broadcast_to(r, blocks.shape).ravel())
            cols.append(np.broadcast_to(c, blocks.shape).ravel())
            vals.append(sign * blocks.ravel())
        return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(size, size))

    return assemble(model.spring_stiffness), assemble(model.spring_damping)


def fastest_mode(model) -> complex:
    """The eigenvalue (1/s) of largest modulus of the rest-pose linearisation."""
    if model.num_springs == 0:
        return 0.0
    K, C = rest_matrices(model)
    inv_m = np.repeat(1.0 / model.mass, 3)
    size = K.shape[0]

    def matvec(y):
        x, v = y[:size], y[size:]
        return np.concatenate([v, -inv_m * (K @ x + C @ v)])

    J = spla.LinearOperator((2 * size, 2 * size), matvec=matvec, dtype=float)
    try:
        value = spla.eigs(J, k=1, which="LM", tol=1e-4, maxiter=5000,
                          v0=np.random.default_rng(0).standard_normal(2 * size),
                          return_eigenvectors=False)[0]
    except spla.ArpackNoConvergence as exc:  # pragma: no cover - take the best estimate
        value = exc.eigenvalues[0] if len(exc.eigenvalues) else -2.0 * np.max(abs(inv_m) * abs(C).sum(1).A1)
    return complex(value)


def stable_dt_limit(integrator: str, eigenvalue: complex) -> float:
    """Largest h (s) with |R(h lambda)| <= 1 for that eigenvalue; inf for implicit Euler."""
    if integrator == "implicit-euler" or eigenvalue == 0:
        return np.inf
    R = STABILITY_POLYNOMIALS[integrator]
    lam = complex(eigenvalue)
    hi = STABILITY_REACH.get(integrator, 4.0) / abs(lam)
    grid = np.linspace(hi / 4000, hi, 4000)
    ok = np.abs(R(grid * lam)) <= 1.0 + 1e-9
    if not ok[0]:
        # no truly stable step (an undamped, purely oscillatory mode under Euler):
        # allow growth of at most 1e-3 per period of the mode instead
        period = 2 * np.pi / abs(lam)
        ok = np.abs(R(grid * lam)) ** (period / grid) <= 1.001
        if not ok[0]:
            return float(grid[0])
    first_bad = np.argmin(ok) if not ok.all() else len(ok)
    return float(grid[first_bad - 1])


def suggest_dt(model, integrator: str, current_dt: float, eigenvalue=None, safety: float = 0.8) -> float:
    """A time step (s) predicted to run stably: ``safety`` times the linear limit."""
    if integrator == "implicit-euler":
        return current_dt / 2.0
    lam = fastest_mode(model) if eigenvalue is None else eigenvalue
    limit = stable_dt_limit(integrator, lam)
    if not np.isfinite(limit):
        return current_dt
    return safety * limit
