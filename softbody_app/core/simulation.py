"""A running simulation: a model, an integrator, a time step and the current state."""
from __future__ import annotations

import numpy as np

from .contact import max_penetration
from .energy import energies
from .errors import SimulationDiverged
from .explicit import RK4, ExplicitEuler, Midpoint
from .model import State, build_model
from .scene import INTEGRATOR_NAMES
from .stability import fastest_mode, stable_dt_limit, suggest_dt

#: |v| above this (m/s) counts as divergence (the template used |v|^2 > 1e6).
SPEED_LIMIT = 1000.0
#: the implicit-solver options (``ImplicitEuler`` arguments, scene ``[solver]`` keys)
IMPLICIT_OPTIONS = ("newton_tolerance", "max_newton_iterations", "cg_tolerance", "linearized", "coarse_level")


def implicit_options(solver) -> dict:
    """The implicit-solver options of a scene's ``solver`` section."""
    return {key: getattr(solver, key) for key in IMPLICIT_OPTIONS}


def make_integrator(name: str, model, **options):
    classes = {"explicit-euler": ExplicitEuler, "midpoint": Midpoint, "rk4": RK4}
    if name == "implicit-euler":
        from .implicit_euler import ImplicitEuler

        return ImplicitEuler(model, **options)
    if name not in classes:
        raise ValueError(f"integrator: must be one of {', '.join(INTEGRATOR_NAMES)} (got {name!r})")
    return classes[name](model)


class Simulation:
    """Steps a ``State`` with a constant ``Model``; the GUI, renderer and CLI drive this.

    ``implicit_options`` are IMPLICIT_OPTIONS (see ``ImplicitEuler``).
    """

    def __init__(self, model, integrator: str = "explicit-euler", dt: float = 0.001,
                 speed_limit: float = SPEED_LIMIT, **implicit_options):
        if not dt > 0:
            raise ValueError(f"dt: must be > 0 s (got {dt})")
        self.model = model
        self.dt = float(dt)
        self.speed_limit = speed_limit
        self.implicit_options = implicit_options
        self._eigenvalue = None
        self.set_integrator(integrator)
        self.reset()

    @classmethod
    def from_scene(cls, scene):
        """The simulation of a scene; ``SceneError`` (on body.n) where it cannot fit in memory."""
        from .preflight import check_memory

        check_memory(scene)  # arithmetic on the scene: a MemoryError traceback is no answer
        s = scene.solver
        return cls(build_model(scene), s.integrator, s.dt, **implicit_options(s))

    # --- control --------------------------------------------------------------------
    def set_integrator(self, name: str, **implicit_options):
        self.implicit_options.update(implicit_options)
        self.integrator = make_integrator(name, self.model, **self.implicit_options)
        self.integrator_name = name

    def reset(self, state: State | None = None):
        self.state = self.model.initial_state() if state is None else state.copy()
        self.steps = 0

    @property
    def time(self) -> float:
        return self.state.t

    # --- stepping -------------------------------------------------------------------
    def step(self, steps: int = 1) -> State:
        """Advance ``steps`` steps; on divergence keep the last good state and raise."""
        for _ in range(steps):
            new = self.integrator.step(self.state, self.dt)
            reason = self._divergence(new)
            if reason:
                suggested, advice = self._divergence_advice()
                raise SimulationDiverged(self.integrator_name, self.dt, self.state.t, reason,
                                         suggested, advice)
            self.state = new
            self.steps += 1
        return self.state

    def steps_in_chunks(self, steps: int, every: int):
        """Take ``steps`` steps, yielding the state after every ``every`` steps and after the last.

        For callers that look at the run as it goes (save frames, check energy); a
        divergence raises from the ``for`` loop, with the last finite state kept.
        """
        done = 0
        while done < steps:
            chunk = min(every, steps - done)
            self.step(chunk)
            done += chunk
            yield self.state

    def advance(self, duration: float) -> State:
        """Advance by ``duration`` s of simulated time (rounded to whole steps)."""
        return self.step(int(round(duration / self.dt)))

    def _divergence(self, state: State) -> str:
        if not (np.isfinite(state.x).all() and np.isfinite(state.v).all()):
            return "a position or velocity is not finite"
        speed2 = float(np.max(np.einsum("ij,ij->i", state.v, state.v), initial=0.0))
        if speed2 > self.speed_limit ** 2:
            return f"a particle speed of {np.sqrt(speed2):.3g} m/s exceeds {self.speed_limit:g} m/s"
        return ""

    def _divergence_advice(self) -> tuple[float, str | None]:
        """(suggested dt, advice text or None for the default) after a diverged step."""
        start = self._divergence(self.state)
        if start:  # the last good state is itself past the limit: no dt helps
            return self.dt, (f"the state it started from is already past the limit ({start}), so no "
                             "time step helps: start slower (body.velocity, body.angular_velocity)")
        if self.integrator_name != "implicit-euler":
            try:
                return self.suggested_dt(), None
            except (ArithmeticError, ValueError, RuntimeError):  # e.g. ARPACK on overflowing springs
                return self.dt / 2, (f"the model's fastest mode could not be computed (its "
                                     f"coefficients overflow?); try a smaller dt or smaller coefficients")
        from .divergence import implicit_advice

        return implicit_advice(self)

    # --- diagnostics ----------------------------------------------------------------
    def energies(self) -> dict:
        return energies(self.model, self.state)

    def max_penetration(self) -> float:
        return max_penetration(self.model, self.state.x)

    def fastest_mode(self) -> complex:
        if self._eigenvalue is None:
            self._eigenvalue = fastest_mode(self.model)
        return self._eigenvalue

    def stable_dt_limit(self, integrator: str | None = None) -> float:
        """The linear stability limit (s) of an integrator on this model."""
        return stable_dt_limit(integrator or self.integrator_name, self.fastest_mode())

    def suggested_dt(self, integrator: str | None = None) -> float:
        name = integrator or self.integrator_name
        return suggest_dt(self.model, name, self.dt, self.fastest_mode())

    @property
    def stats(self) -> dict:
        """Work counters since construction: steps and the integrator's own counts."""
        counts = {"steps": self.steps}
        accel = getattr(self.integrator, "accel", None)
        if accel is not None:
            counts["force_evaluations"] = accel.evaluations
        counts.update(getattr(self.integrator, "counters", {}))
        return counts
