"""A running simulation: a model, an integrator, a time step and the current state."""
from __future__ import annotations

import dataclasses

import numpy as np

from . import parallel
from .contact import max_penetration
from .energy import energies
from .adaptive import DEFAULT_RTOL, Dop853, DormandPrince, tolerances
from .errors import SceneError, SimulationDiverged, StepNotConverged, StepSizeUnderflow
from .explicit import RK4, ExplicitEuler, Midpoint
from .grab import GrabSpring, Release, default_grab_damping, default_grab_stiffness
from .lattice import SPRING_TYPES
from .model import State, _readonly, build_model
from .pins import Pins
from .scene import ADAPTIVE_INTEGRATORS, INTEGRATOR_NAMES
from .stability import fastest_mode, stable_dt_limit, suggest_dt

#: |v| above this (m/s) counts as divergence (the template used |v|^2 > 1e6).
SPEED_LIMIT = 1000.0
#: the implicit-solver options (``ImplicitEuler`` arguments, scene ``[solver]`` keys)
IMPLICIT_OPTIONS = ("newton_tolerance", "max_newton_iterations", "cg_tolerance", "linearized", "coarse_level")
#: the adaptive integrators' options (scene ``[solver]`` keys)
ADAPTIVE_OPTIONS = ("rtol", "atol")


def is_adaptive(name: str) -> bool:
    """True for an error-controlled integrator: dt is its first trial step and upper bound."""
    return name in ADAPTIVE_INTEGRATORS


def implicit_options(solver) -> dict:
    """The implicit-solver options of a scene's ``solver`` section."""
    return {key: getattr(solver, key) for key in IMPLICIT_OPTIONS}


def make_integrator(name: str, model, **options):
    """The integrator called ``name``; options: IMPLICIT_OPTIONS for implicit Euler,
    ADAPTIVE_OPTIONS for the adaptive ones (each ignores the other's)."""
    classes = {"explicit-euler": ExplicitEuler, "midpoint": Midpoint, "rk4": RK4}
    if name == "implicit-euler":
        from .implicit_euler import ImplicitEuler

        return ImplicitEuler(model, **{k: v for k, v in options.items() if k not in ADAPTIVE_OPTIONS})
    if name in ADAPTIVE_INTEGRATORS:
        adaptive = {"dopri5": DormandPrince, "dop853": Dop853}[name]
        return adaptive(model, **{k: v for k, v in options.items() if k in ADAPTIVE_OPTIONS})
    if name not in classes:
        raise ValueError(f"integrator: must be one of {', '.join(INTEGRATOR_NAMES)} (got {name!r})")
    return classes[name](model)


class Simulation:
    """Steps a ``State`` with a constant ``Model``; the GUI, renderer and CLI drive this.

    ``implicit_options`` are IMPLICIT_OPTIONS (see ``ImplicitEuler``).  ``pinned``:
    indices of particles fixed in place (``pin``).  ``rtol`` and ``atol`` (m and m/s, a
    number or a pair) are the adaptive integrators' tolerances (``core.adaptive``); with
    one of those, every step covers dt exactly in as many error-controlled steps as needed.
    ``threads``: how many threads a step
    uses (None: every core; ``threads_in_use`` is one for a small model); the states do not
    depend on it, bit for bit (``core.parallel``).

    The user's hand acts through ``grab``/``move_grab``/``release`` (a spring from one
    particle to a target, ``core.grab``) and ``pin``/``unpin`` (constraints, ``core.pins``);
    ``set_material`` changes the springs', particles' and contact's constants keeping the
    state.  Every integrator honours all three.
    """

    def __init__(self, model, integrator: str = "explicit-euler", dt: float = 0.001,
                 speed_limit: float = SPEED_LIMIT, pinned=(), rtol: float = DEFAULT_RTOL, atol=None,
                 threads: int | None = None, **implicit_options):
        _check_number("dt", dt, low=0.0, low_open=True)  # an infinite step runs no physics
        self.threads = threads
        self.model = model
        self.dt = float(dt)
        self.speed_limit = speed_limit
        self.implicit_options = implicit_options
        self.tolerances = {"rtol": rtol, "atol": atol}
        self._eigenvalue = None
        self.pins = Pins(model.num_particles, pinned)
        self.grab_spring: GrabSpring | None = None
        self._grab_rule = None  # (dt, integrator) of a default-stiffness grab
        self.release_time = None  # s: when a scheduled release (``release(after=...)``) lets go
        self.last_release: Release | None = None  # the particle's velocity as the hand opened
        #: simulated times (s) at which ``set_material`` changed the model (the energy plot marks them)
        self.material_changes: list = []
        self.player = None  # an interaction script being replayed (``play``)
        self.set_integrator(integrator)
        self.reset()

    @classmethod
    def from_scene(cls, scene):
        """The simulation of a scene; ``SceneError`` (on body.n) where it cannot fit in memory."""
        from .preflight import check_memory

        check_memory(scene)  # arithmetic on the scene: a MemoryError traceback is no answer
        s = scene.solver
        model = build_model(scene)
        for b, (info, spec) in enumerate(zip(model.bodies, scene.bodies)):
            if spec.pinned and max(spec.pinned) >= info.num_particles:  # else it pins another body
                key = "body" if len(scene.bodies) == 1 else f"bodies[{b}]"
                raise SceneError(f"{key}.pinned: particle indices must be < {info.num_particles}, this "
                                 f"{spec.shape}'s particle count (got {max(spec.pinned)})")
        pinned = [info.start + i for info, spec in zip(model.bodies, scene.bodies) for i in (spec.pinned or ())]
        return cls(model, s.integrator, s.dt, pinned=pinned, rtol=s.rtol, atol=s.atol,
                   threads=s.threads, **implicit_options(s))

    # --- control --------------------------------------------------------------------
    def set_integrator(self, name: str, **options):
        """Switch integrator; options: IMPLICIT_OPTIONS and ADAPTIVE_OPTIONS (rtol, atol)."""
        self.tolerances.update({k: v for k, v in options.items() if k in ADAPTIVE_OPTIONS})
        self.implicit_options.update({k: v for k, v in options.items() if k not in ADAPTIVE_OPTIONS})
        options = self.tolerances if is_adaptive(name) else self.implicit_options
        self.integrator = make_integrator(name, self.model, **options)
        self.integrator_name = name
        self.integrator.pins = self.pins
        self.integrator.grab = self.grab_spring

    def set_tolerances(self, rtol: float, atol=None) -> None:
        """The adaptive integrators' tolerances (``core.adaptive.tolerances``), applied to the
        running one at once (its step and counters go on); fixed-step ones keep them for later."""
        values = tolerances(rtol, atol)  # ValueError naming rtol or atol
        self.tolerances = {"rtol": rtol, "atol": atol}
        if getattr(self.integrator, "adaptive", False):
            self.integrator.rtol, self.integrator.atol_x, self.integrator.atol_v = values

    def reset(self, state: State | None = None):
        self.state = self.model.initial_state() if state is None else state.copy()
        self.pins.hold(self.state.x, self.state.v, self.state.x)  # pinned particles start at rest
        self.release()
        self.steps = 0
        self.material_changes = []
        if self.player is not None:
            self.player.next = 0  # a replayed script starts over with the run

    # --- the user's hand ---------------------------------------------------------------
    def _particle(self, particle) -> int:
        n = self.model.num_particles
        if isinstance(particle, bool) or not isinstance(particle, (int, np.integer)) or not 0 <= particle < n:
            raise ValueError(f"particle: must be an integer in [0, {n - 1}] (got {particle!r})")
        return int(particle)

    @staticmethod
    def _point(target, name="target") -> np.ndarray:
        point = np.asarray(target, dtype=float)
        if point.shape != (3,) or not np.isfinite(point).all():
            raise ValueError(f"{name}: must be 3 finite numbers [x, y, z] m (got {target!r})")
        return point

    def default_grab_stiffness(self, particle: int) -> float:
        """N/m: ``grab.default_grab_stiffness`` for this particle's mass, dt and integrator:
        k = m / (4 h^2) with h = dt, or for implicit Euler h = min(dt, 1 ms)."""
        return default_grab_stiffness(self.model.mass[self._particle(particle)], self.dt,
                                      implicit=self.integrator_name == "implicit-euler")

    def grab(self, particle: int, target, stiffness: float | None = None,
             damping: float | None = None) -> GrabSpring:
        """Pull ``particle`` toward ``target`` (m) with a damped zero-rest-length spring.

        stiffness: N/m; by default k = m / (4 h^2) with h = dt for the explicit methods and
        h = min(dt, 1 ms) for implicit Euler (``core.grab``): the particle alone would
        swing at half a radian a step.  damping: N s/m, relative to the hand's velocity,
        by default half of critical for the particle alone, c = sqrt(k m).  Together they
        keep the particle's own mode inside every explicit method's stability region and
        bring it onto a moved target within a few steps (a fast drag, 10-20 m/s, still
        deforms the body enough to take explicit Euler above 1 ms and RK4 at 2 ms out;
        docs/interaction.md); at 1 ms (and with implicit Euler at any dt) the default cube's 1 kg
        particles get k = 250 kN/m, so the whole cube would hang 4 cm below the hand.
        With both left to the rule, they follow it when dt or the integrator changes
        during the grab.  A new grab replaces the old one.
        """
        particle = self._particle(particle)
        # a default hand follows the rule when dt or the integrator changes while it holds
        self._grab_rule = (self.dt, self.integrator_name) if stiffness is None and damping is None else None
        if stiffness is None:
            stiffness = self.default_grab_stiffness(particle)
        stiffness = _check_number("stiffness", stiffness, low=0.0, low_open=True)
        if damping is None:
            damping = default_grab_damping(stiffness, self.model.mass[particle])
        damping = _check_number("damping", damping, low=0.0)
        self.release_time = None  # a new grab replaces the old hand, follow-through and all
        self.grab_spring = GrabSpring(particle, self._point(target), stiffness, damping,
                                      time=self.state.t)
        self.integrator.grab = self.grab_spring
        return self.grab_spring

    def _follow_grab_rule(self) -> None:
        """The default stiffness and damping for the current dt and integrator (a hand set
        for 1/60 s implicit Euler would make explicit Euler at 1 ms diverge, and one set for
        1 ms would be needlessly soft at a larger step)."""
        spring = self.grab_spring
        spring.stiffness = self.default_grab_stiffness(spring.particle)
        spring.damping = default_grab_damping(spring.stiffness, self.model.mass[spring.particle])
        self._grab_rule = (self.dt, self.integrator_name)

    def move_grab(self, target, velocity=(0.0, 0.0, 0.0), glide: float | None = None) -> None:
        """Move the hand to ``target`` (m) now, moving on at ``velocity`` (m/s) for ``glide``
        s (None: until the next move), then holding still.  The GUI passes the mouse's
        velocity and one interval of its events, so the target glides between frames, the
        particle leaves with that velocity on release, and a stalled event loop cannot carry
        the target past the cursor.  An error if nothing is grabbed."""
        if self.grab_spring is None:
            raise ValueError("move_grab: no particle is grabbed (call grab first)")
        if glide is None:
            glide = np.inf
        elif isinstance(glide, bool) or not isinstance(glide, (int, float)) or not glide >= 0.0:
            raise ValueError(f"move_grab: glide must be a number >= 0 s or None (got {glide!r})")
        self.grab_spring.move(self._point(target), self._point(velocity, "velocity"), self.state.t,
                              float(glide))

    def release(self, after: float = 0.0) -> None:
        """Let go: the spring goes, the particle keeps its velocity.  With ``after`` > 0 s the
        hand holds on for that much more simulated time (a throw's follow-through) and lets
        go at the step nearest it, however many steps the caller takes at once."""
        after = _check_number("after", after, low=0.0)
        if after > 0.0 and self.grab_spring is not None:
            self.release_time = self.state.t + after
            return
        self.release_time = None
        if self.grab_spring is not None:
            p = self.grab_spring.particle
            self.last_release = Release(p, self.state.t, self.state.v[p].copy())
        self.grab_spring = None
        if hasattr(self, "integrator"):
            self.integrator.grab = None

    @property
    def grabbed(self) -> int | None:
        return None if self.grab_spring is None else self.grab_spring.particle

    @property
    def pinned(self) -> list:
        """Indices of the pinned particles, ascending."""
        return self.pins.as_list()

    def pin(self, indices) -> None:
        """Fix particles in place from now on (a constraint: they do not move at all)."""
        self.pins.add(indices)
        v = self.state.v.copy()
        self.pins.zero_rows(v)
        self.state = State(self.state.x, v, self.state.t)

    def unpin(self, indices) -> None:
        """Free pinned particles (they start at rest where they were held)."""
        self.pins.remove(indices)

    def play(self, script) -> None:
        """Replay an ``interaction.InteractionScript`` as the simulation runs from now on:
        each event applies at the step nearest its time (None stops replaying)."""
        from .interaction import ScriptPlayer

        self.player = None if script is None else ScriptPlayer(script)

    # --- live material ---------------------------------------------------------------
    def set_material(self, *, stiffness=None, damping=None, mass=None, friction=None,
                     restitution=None, body=None) -> None:
        """Change material constants keeping the state (x, v, t bit for bit) and pins and grab.

        stiffness (N/m) and damping (N s/m): one number for every spring type or a dict
        ``{type: value}``; mass: kg per particle; friction: Coulomb mu; restitution: e.
        body: the index of the one body whose springs and masses change (None: every body);
        the other bodies keep theirs.
        A spring type the model (or that body) was built without (K = D = 0) cannot be given
        springs here: that changes the springs themselves, which needs a new model (ValueError).
        """
        m = self.model
        changes = {}
        particles = np.ones(m.num_particles, dtype=bool)
        if body is not None:
            count = len(getattr(m, "bodies", ()) or ()) or 1
            if isinstance(body, bool) or not isinstance(body, (int, np.integer)) or not 0 <= body < count:
                raise ValueError(f"body: must be an integer in [0, {count - 1}] (got {body!r})")
            particles = np.asarray(m.body) == body if getattr(m, "body", None) is not None else particles
        springs = particles[m.spring_ends[:, 0]]  # springs never join two bodies
        for name, value in (("spring_stiffness", stiffness), ("spring_damping", damping)):
            if value is None:
                continue
            array = getattr(m, name).copy()
            if not isinstance(value, dict):  # every spring the model (or the body) has
                array[springs] = _check_number(name, value, low=0.0)
                changes[name] = _readonly(array)
                continue
            for kind, number in value.items():
                if kind not in SPRING_TYPES:
                    raise ValueError(f"{name}: spring type must be one of {', '.join(SPRING_TYPES)} (got {kind!r})")
                _check_number(f"{name}.{kind}", number, low=0.0)
                of_type = (m.spring_type == SPRING_TYPES.index(kind)) & springs
                if not of_type.any():
                    if number == 0.0:
                        continue
                    raise ValueError(f"{name}.{kind}: the model has no {kind} springs; a new model is needed")
                array[of_type] = float(number)
            changes[name] = _readonly(array)
        if mass is not None:
            _check_number("mass", mass, low=0.0, low_open=True)
            array = m.mass.copy()
            array[particles] = float(mass)
            changes["mass"] = _readonly(array)
        contact = {}
        if friction is not None:
            contact["friction"] = _check_number("friction", friction, low=0.0)
        if restitution is not None:
            contact["restitution"] = _check_number("restitution", restitution, low=0.0, high=1.0)
        if contact:
            changes["contact"] = dataclasses.replace(m.contact, **contact)
        if not changes:
            return
        self.model = dataclasses.replace(m, **changes)
        old = self.integrator
        self._eigenvalue = None
        self.set_integrator(self.integrator_name)
        # the work counters run on across the change
        counters = getattr(old, "counters", None)
        if counters is not None:
            self.integrator.counters = counters
        accel = getattr(old, "accel", None)
        if accel is not None:
            self.integrator.accel.evaluations = accel.evaluations
        if getattr(old, "adaptive", False):  # the controller's step goes on too
            self.integrator.h = old.h
        self.material_changes.append(self.state.t)

    @property
    def time(self) -> float:
        return self.state.t

    @property
    def threads(self) -> int | None:
        """The threads asked for (None: every core); ValueError unless an integer in [1, cores]."""
        return self._threads

    @threads.setter
    def threads(self, count: int | None) -> None:
        self._threads = None if count is None else parallel.check_threads(count)

    @property
    def threads_in_use(self) -> int:
        """The threads a step uses: ``threads`` (None: every core), one for a small model."""
        return parallel.threads_for(self.model.num_particles, self.threads)

    # --- stepping -------------------------------------------------------------------
    def step(self, steps: int = 1) -> State:
        """Advance ``steps`` steps; on divergence keep the last good state and raise."""
        parallel.use_threads(self.threads_in_use)
        for _ in range(steps):
            self._take(self.dt)
        return self.state

    def _take(self, dt: float) -> None:
        """One step of dt s (for an adaptive integrator: exactly dt in error-controlled steps)."""
        if self.player is not None:
            self.player.apply_due(self)
        if self.release_time is not None and self.state.t + 0.5 * dt >= self.release_time:
            self.release()
        if self.grab_spring is not None:
            if self._grab_rule is not None and self._grab_rule != (self.dt, self.integrator_name):
                self._follow_grab_rule()
            self.grab_spring.advance_to(self.state.t + dt)  # the hand at the step's end
        try:
            if getattr(self.integrator, "adaptive", False):  # self.dt bounds its steps
                new = self.integrator.step(self.state, dt, max_step=self.dt)
            else:
                new = self.integrator.step(self.state, dt)
        except StepNotConverged as exc:  # implicit Euler, even in halved substeps
            raise SimulationDiverged(self.integrator_name, self.dt, self.state.t, str(exc),
                                     self.suggested_dt()) from exc
        except StepSizeUnderflow as exc:  # the controller gave up: a divergence, never a hang
            raise SimulationDiverged(
                self.integrator_name, self.dt, exc.time, str(exc), self.dt,
                f"loosen solver.rtol/solver.atol (now {self.tolerances['rtol']:g}/"
                f"{self.tolerances['atol'] or self.tolerances['rtol']}), or use the implicit-euler "
                "integrator for a stiff scene") from exc
        reason = self._divergence(new)
        if reason:
            suggested, advice = self._divergence_advice()
            raise SimulationDiverged(self.integrator_name, self.dt, self.state.t, reason,
                                     suggested, advice)
        self.state = new
        self.steps += 1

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
        """Advance by ``duration`` s of simulated time (rounded to whole steps of dt; an
        adaptive integrator lands exactly on the time, in whole steps of dt and one shorter
        last step)."""
        if not is_adaptive(self.integrator_name):
            return self.step(int(round(duration / self.dt)))
        target = self.state.t + duration
        self.step(int(np.floor(duration / self.dt * (1 + 1e-12))))
        rest = target - self.state.t
        if rest > 1e-12 * max(1.0, abs(target)):
            self._take(rest)
        return self.state

    def _divergence(self, state: State) -> str:
        finite, speed2 = parallel.speed_check(state.x, state.v)
        if not finite:
            return "a position or velocity is not finite"
        if speed2 > self.speed_limit ** 2:
            return f"a particle speed of {np.sqrt(speed2):.3g} m/s exceeds {self.speed_limit:g} m/s"
        return ""

    def _divergence_advice(self) -> tuple[float, str | None]:
        """(suggested dt, advice text or None for the default) after a diverged step."""
        start = self._divergence(self.state)
        if start:  # the last good state is itself past the limit: no dt helps
            return self.dt, (f"the state it started from is already past the limit ({start}), so no "
                             "time step helps: start slower (body.velocity, body.angular_velocity)")
        if is_adaptive(self.integrator_name):
            try:
                suggested = self.suggested_dt()
            except (ArithmeticError, ValueError, RuntimeError):
                suggested = self.dt / 2
            rtol = self.tolerances["rtol"]
            # a tolerance that lets an unstable mode grow a little per step is what diverges;
            # a smaller bound on the step helps too, where the linear limit is a sensible one
            bound = (f", or dt={suggested:.3g} s as the step's upper bound"
                     if 1e-3 * self.dt < suggested < self.dt else "")
            return suggested, (f"try a tighter solver.rtol={rtol / 100:g} (now {rtol:g}){bound}, "
                               "or the implicit-euler integrator")
        if self.integrator_name != "implicit-euler":
            try:
                return self.suggested_dt(), None
            except (ArithmeticError, ValueError, RuntimeError):  # e.g. ARPACK on overflowing springs
                return self.dt / 2, ("the model's fastest mode could not be computed (its "
                                     "coefficients overflow?); try a smaller dt or smaller coefficients")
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
        if getattr(self.integrator, "adaptive", False) and counts.get("last_dt") is None:
            counts["last_dt"] = self.dt  # nothing taken yet: the first trial step
        return counts


def _check_number(name, value, low=None, high=None, low_open=False) -> float:
    ok = (not isinstance(value, bool) and isinstance(value, (int, float, np.floating))
          and np.isfinite(value))
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value <= high
    if not ok:
        allowed = (f"in [{low:g}, {high:g}]" if high is not None
                   else f"{'>' if low_open else '>='} {low:g}")
        raise ValueError(f"{name}: must be a number {allowed} (got {value!r})")
    return float(value)
