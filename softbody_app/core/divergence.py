"""What would run where implicit Euler diverged: a smaller step or more damping, tried.

Backward Euler has no linear stability limit, so the explicit methods' rule (a fraction of
2/|lambda|) says nothing here; what diverges is the nonlinear step (a Newton solve thrown far
by contact or huge spring forces).  So instead of predicting, this retries the step that
diverged, from the last good state with fresh integrators: first at dt/2, dt/4, ... (covering
the same span of time), then at the same dt with the dampers 2, 4 and 10 times stronger.  The
first that gets through is suggested; if none does, the message says so.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

#: step halvings tried (dt/2 ... dt/2**HALVINGS) and damper factors tried at the user's dt
HALVINGS = 4
DAMPING_FACTORS = (2.0, 4.0, 10.0)
#: wall-time budget (s) for the retries; a large body gets fewer of them
BUDGET = 5.0


def _runs(sim, model, dt: float, steps: int, deadline: float) -> bool:
    from .simulation import make_integrator

    integrator = make_integrator(sim.integrator_name, model, **sim.implicit_options)
    state = sim.state.copy()
    for _ in range(steps):
        if time.perf_counter() > deadline:
            return False
        try:
            state = integrator.step(state, dt)
        except (FloatingPointError, ValueError, ArithmeticError, np.linalg.LinAlgError):
            return False
        if sim._divergence(state):
            return False
    return True


def implicit_advice(sim) -> tuple[float, str]:
    """(suggested dt, advice) for ``sim`` whose last implicit step from ``sim.state`` diverged."""
    deadline = time.perf_counter() + BUDGET
    for k in range(1, HALVINGS + 1):
        dt = sim.dt / 2 ** k
        if _runs(sim, sim.model, dt, 2 ** k, deadline):
            return dt, f"dt={dt:.3g} s gets through that step (tried from the last good state)"
    damping = sim.model.spring_damping
    if damping.size:
        for factor in DAMPING_FACTORS:
            stronger = dataclasses.replace(sim.model, spring_damping=damping * factor)
            if _runs(sim, stronger, sim.dt, 1, deadline):
                top = float(damping.max()) * factor
                return sim.dt / 2, (f"dampers {factor:g} times stronger (damper coefficient "
                                    f"{top:g} N s/m, --damper-k) get through that step at this dt "
                                    f"(tried from the last good state)")
    return sim.dt / 2 ** HALVINGS, (f"neither dt down to {sim.dt / 2 ** HALVINGS:.3g} s nor dampers up "
                                    f"to {DAMPING_FACTORS[-1]:g} times stronger get through that step; "
                                    "check the start (body, colliders) and the coefficients")
