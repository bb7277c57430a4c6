"""The model as a first-order ODE y' = F(y), y = (x, v) flattened, for ``solve_ivp``.

F is built on ``softbody_app.core.explicit.Accelerations`` so that SciPy integrates
exactly the right-hand side our integrators use (no contact: the smooth case only).
The analytic Jacobian is what a careful SciPy user would hand to Radau and BDF:

  dF/dy = [[0, I], [M^-1 df/dx, M^-1 df/dv]]

with, for a spring of direction u = d/l (d = x_a - x_b, l = |d|, w = v_a - v_b,
P = I - u u^T), the block on (a, a):
  df/dx = -K [u u^T + (1 - r/l) P] - (D/l) [u w^T P + (w.u) P]
  df/dv = -D u u^T
and the opposite blocks on (a, b) and (b, a), the same block on (b, b).
"""
from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from ..core.explicit import Accelerations


class BudgetExceeded(RuntimeError):
    """A run went over its CPU-time budget (s) and was abandoned."""


#: the budget is checked every this many evaluations: the CPU clock costs a few us a read
BUDGET_CHECK_EVERY = 64


class FlatSystem:
    """F(t, y) and dF/dy for y = (x, v) of shape (6N,), in SI units (m, m/s)."""

    def __init__(self, model, budget_seconds: float = np.inf):
        self.model = model
        self.accel = Accelerations(model)
        self.size = 3 * model.num_particles
        self.inv_mass3 = np.repeat(1.0 / model.mass, 3)
        self.budget_seconds = budget_seconds
        self.jacobian_evaluations = 0
        self._start = time.process_time()
        self._calls = 0
        self._pattern = None

    def start_clock(self):
        self._start = time.process_time()

    def initial_y(self) -> np.ndarray:
        state = self.model.initial_state()
        return np.concatenate([state.x.ravel(), state.v.ravel()])

    def rhs(self, t, y):
        # CPU time, as the bench's timing: a loaded host must not abandon a run it would finish
        self._calls += 1
        if self._calls % BUDGET_CHECK_EVERY == 0 and time.process_time() - self._start > self.budget_seconds:
            raise BudgetExceeded(f"over the {self.budget_seconds:g} s CPU budget")
        n = self.model.num_particles
        x = y[:self.size].reshape(n, 3)
        v = y[self.size:].reshape(n, 3)
        return np.concatenate([y[self.size:], self.accel(x, v).ravel()])

    @property
    def evaluations(self) -> int:
        return self.accel.evaluations

    # --- Jacobian ---------------------------------------------------------------------
    def _block_indices(self):
        """Row/column indices of the four 3x3 blocks of every spring in a (3N, 3N) matrix."""
        ends = self.model.spring_ends
        k = np.arange(3)
        rows, cols = [], []
        for p, q in ((0, 0), (1, 1), (0, 1), (1, 0)):
            r = 3 * ends[:, p][:, None, None] + k[None, :, None]
            c = 3 * ends[:, q][:, None, None] + k[None, None, :]
            rows.append(np.broadcast_to(r, (len(ends), 3, 3)).ravel())
            cols.append(np.broadcast_to(c, (len(ends), 3, 3)).ravel())
        return np.concatenate(rows), np.concatenate(cols)

    def _assemble(self, blocks_dx, blocks_dv):
        """The (6N, 6N) CSC Jacobian from per-spring (S, 3, 3) blocks of df_a/dx_a, df_a/dv_a."""
        if self._pattern is None:
            self._pattern = self._block_indices()
        rows, cols = self._pattern
        size = self.size
        signs = np.array([1.0, 1.0, -1.0, -1.0])[:, None, None, None]
        vx = (signs * blocks_dx[None]).ravel()
        vv = (signs * blocks_dv[None]).ravel()
        inv_m = self.inv_mass3
        eye = np.arange(size)
        all_rows = np.concatenate([eye, size + rows, size + rows])
        all_cols = np.concatenate([size + eye, cols, size + cols])
        values = np.concatenate([np.ones(size), inv_m[rows] * vx, inv_m[rows] * vv])
        return sp.csc_matrix((values, (all_rows, all_cols)), shape=(2 * size, 2 * size))

    def jacobian(self, t, y):
        m = self.model
        n = m.num_particles
        x = y[:self.size].reshape(n, 3)
        v = y[self.size:].reshape(n, 3)
        a, b = m.spring_ends[:, 0], m.spring_ends[:, 1]
        d = x[a] - x[b]
        length = np.linalg.norm(d, axis=1)
        inv = np.where(length > 0, 1.0 / np.maximum(length, 1e-300), 0.0)
        u = d * inv[:, None]
        w = v[a] - v[b]
        uu = u[:, :, None] * u[:, None, :]
        P = np.eye(3)[None] - uu
        k = m.spring_stiffness[:, None, None]
        c = m.spring_damping[:, None, None]
        closing = np.einsum("ij,ij->i", w, u)[:, None, None]
        uwP = np.einsum("si,sj,sjk->sik", u, w, P)
        dfdx = -k * (uu + (1.0 - m.rest_length * inv)[:, None, None] * P) \
            - c * inv[:, None, None] * (uwP + closing * P)
        dfdv = -c * uu
        self.jacobian_evaluations += 1
        return self._assemble(dfdx, dfdv)

    def sparsity(self):
        """The Jacobian's nonzero pattern (what ``jac_sparsity`` expects)."""
        ones = np.ones((self.model.num_springs, 3, 3))
        J = self._assemble(ones, ones)
        J.data[:] = 1.0
        return J
