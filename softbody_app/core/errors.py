"""Errors a user can cause (bad scene input) or meet (a diverging simulation)."""
from __future__ import annotations


class SceneError(ValueError):
    """Bad scene input; the message is one line naming the key and what is allowed."""


class SimulationDiverged(RuntimeError):
    """The state stopped being finite or a speed exceeded the bound.

    ``suggested_dt`` (s) is a time step predicted stable from the model's fastest mode.

    ``advice`` (optional) replaces the default "try dt=..." ending where the caller knows
    better what helps (implicit Euler, a start already past the speed limit).
    """

    def __init__(self, integrator: str, dt: float, time: float, reason: str, suggested_dt: float,
                 advice: str | None = None):
        self.integrator = integrator
        self.dt = dt
        self.time = time
        self.reason = reason
        self.suggested_dt = suggested_dt
        if advice is None:
            advice = f"try dt={suggested_dt:.3g} s or smaller"
            if integrator != "implicit-euler":
                advice += ", or the implicit-euler integrator"
        self.advice = advice
        super().__init__(f"simulation diverged: {integrator} with dt={dt:g} s at t={time:.4f} s "
                         f"({reason}); {advice}")


class StepNotConverged(RuntimeError):
    """An implicit step whose Newton solve met its tolerance neither at the step's dt nor
    in halved substeps; the message says what was tried.  ``Simulation.step`` reports it
    as ``SimulationDiverged``."""


class StepSizeUnderflow(RuntimeError):
    """An adaptive integrator's controller asked for a step below its floor (s): the
    tolerance cannot be met there (a stiff or singular right-hand side).  ``Simulation.step``
    reports it as ``SimulationDiverged``."""

    def __init__(self, integrator: str, step: float, time: float, floor: float):
        self.integrator = integrator
        self.step = step
        self.time = time
        self.floor = floor
        super().__init__(f"{integrator}'s step fell to {step:.3g} s at t={time:.4f} s, below the "
                         f"{floor:g} s floor: the tolerance cannot be met")
