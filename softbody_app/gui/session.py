"""The GUI's controller: scene, simulation and run state, with no Qt (napari-style).

Widgets only call these methods and read these attributes, so everything the window
does to the physics is unit-testable without a display.  The session holds no physics
either: it calls ``Simulation`` (step, dt, set_integrator, energies, suggested_dt).
"""
from __future__ import annotations

import collections
import math
import time

import numpy as np

from ..core import Simulation, SimulationDiverged
from ..core.interaction import InteractionRecorder
from ..core.lattice import SPRING_TYPES
from ..core.simulation import IMPLICIT_OPTIONS
from .body_selection import body_keys, body_names, refine_values, scene_bodies
from .energy_history import EnergyHistory

#: scene sections whose values are baked into the constant ``Model``: changing one
#: needs a new model and restarts the run; solver and camera values apply at once,
#: and so do the material constants (MATERIAL_KEYS) and pins, keeping the state.
MODEL_SECTIONS = ("body", "springs", "bodies", "body_contact", "colliders", "contact", "world")
#: dotted keys applied live by ``Simulation.set_material``: they change neither the
#: particles nor the springs' layout, so the run goes on from the same state
MATERIAL_KEYS = frozenset({"body.mass", "contact.friction", "contact.restitution"}
                          | {f"springs.{t}.{c}" for t in SPRING_TYPES for c in ("stiffness", "damping")})

#: longest wall gap (s) one real-time frame catches up; a stall (dialog, drag) is not replayed
MAX_CATCH_UP = 0.25
#: longest stepping (s of compute) in one frame: clicks and keys wait at most about this
MAX_STEP_BUDGET = 0.1
#: s of simulated time between energy samples within one frame
ENERGY_INTERVAL = 0.01
#: s: one step per frame of a 60 Hz display, the large step implicit Euler is for
DISPLAY_STEP = 1 / 60


class Session:
    """One running experiment: the current ``Scene``, its ``Simulation`` and how to drive it.

    ``advance_frame`` is called once per displayed frame.  In real-time mode it takes as
    many steps as the wall time since the last frame asks for, at most as many as fit in
    ``step_budget`` seconds of compute (measured), so the window keeps its frame rate and
    the real-time factor drops below 1 instead.  Otherwise it takes ``steps_per_frame``.
    """

    def __init__(self, scene, *, frame_interval: float = 1 / 60, step_budget: float = 0.010,
                 history_capacity: int = 6000, clock=time.perf_counter):
        self.clock = clock
        self.frame_interval = frame_interval   # s of wall time per displayed frame
        self.step_budget = step_budget         # s of compute per frame for stepping
        self.realtime = True
        self.steps_per_frame = 8               # the template's 8 steps at 60 Hz
        self.running = False
        self.divergence: SimulationDiverged | None = None
        self.history = EnergyHistory(history_capacity)
        self.seconds_per_step = None           # s, running mean of measured step cost
        self._debt = 0.0                       # s of simulated time owed to real time
        self._last_frame_wall = None
        self._rate_window = collections.deque(maxlen=120)  # (wall s, simulated s)
        self.selected_body = 0                 # the body the material and scene panels edit
        self._build(scene)

    # --- scene and model ------------------------------------------------------------
    def _build(self, scene) -> None:
        self.scene = scene
        self.sim = Simulation.from_scene(scene)
        self.seconds_per_step = None
        if not 0 <= self.selected_body < len(scene_bodies(scene)):
            self.selected_body = 0  # a scene with fewer bodies
        self._restart()

    def _restart(self) -> None:
        self.divergence = None
        self.recorder = InteractionRecorder()  # what the hand did since t = 0
        self.history.clear()
        self._debt = 0.0
        self._rate_window.clear()
        self._sample_energy()

    def load(self, scene) -> str:
        """Replace the whole scene (a loaded file or preset): new model, run restarted."""
        self._build(scene)
        return f"loaded {scene.title or 'scene'}: new model, run reset to t = 0"

    def change(self, values: dict) -> str:
        """Apply dotted scene values (``{"solver.dt": 0.002}``); a message for the status bar.

        Solver values, material values (MATERIAL_KEYS) and pins apply to the running
        simulation; other body, springs, colliders, contact and world values build a new
        model and restart at t = 0.

        Raises ``SceneError`` (validated by the core) and leaves everything unchanged then.
        """
        if "body.n" in values and self.scene.body.pinned and "body.pinned" not in values:
            # pins name lattice sites (a n + b) n + c: with another n they are other particles
            values = {**values, "body.pinned": []}
        scene = self.scene.with_values(values)
        sections = {key.split(".", 1)[0] for key in values}
        if set(values) == {"body.pinned"}:
            self._set_pins(scene)
            return f"pins: {len(self.sim.pinned)} particles, applied at t = {self.sim.time:.3f} s"
        if set(values) <= MATERIAL_KEYS and self._apply_material(scene, values):
            return f"{_describe(values)}: applied live at t = {self.sim.time:.3f} s"
        body = _body_material(values)
        if body is not None and self._apply_body_material(scene, body, values):
            return f"{_describe(values)}: applied live to body {body} at t = {self.sim.time:.3f} s"
        if sections & set(MODEL_SECTIONS):
            self._build(scene)
            return f"{_describe(values)}: new model, run reset to t = 0"
        self.scene = scene
        solver = scene.solver
        if "solver.dt" in values:
            self.sim.dt = solver.dt
        if "solver.threads" in values:
            self.sim.threads = solver.threads
        options = {k: getattr(solver, k) for k in IMPLICIT_OPTIONS if f"solver.{k}" in values}
        if "solver.integrator" in values or options:
            self.sim.set_integrator(solver.integrator, **options)
        if "solver.rtol" in values or "solver.atol" in values:
            self.sim.set_tolerances(solver.rtol, solver.atol)
        if sections & {"solver"}:
            self.divergence = None  # a new dt or integrator may run on from the kept state
            self._debt = 0.0
        return f"{_describe(values)}: applied at t = {self.sim.time:.3f} s"

    def _apply_material(self, scene, values) -> bool:
        """Material values onto the running simulation (state kept); False where the model
        lacks what they need (a spring type built without springs): then it is rebuilt."""
        stiffness = {t: getattr(scene.springs, t).stiffness for t in SPRING_TYPES
                     if f"springs.{t}.stiffness" in values}
        damping = {t: getattr(scene.springs, t).damping for t in SPRING_TYPES
                   if f"springs.{t}.damping" in values}
        try:
            self.sim.set_material(
                stiffness=stiffness or None, damping=damping or None,
                mass=scene.body.particle_mass if "body.mass" in values else None,
                friction=scene.contact.friction if "contact.friction" in values else None,
                restitution=scene.contact.restitution if "contact.restitution" in values else None)
        except ValueError:
            return False
        self.scene = scene
        self.divergence = None  # stiffer or lighter may run on from the kept state, or diverge anew
        return True

    def _apply_body_material(self, scene, body: int, values) -> bool:
        """Springs' K, D and particle mass of one body onto the running simulation (its
        other bodies untouched, state kept); False where it needs a new model (the core has
        no per-body ``set_material``, or a spring type the body was built without)."""
        spec = scene_bodies(scene)[body]
        prefix = f"bodies.{body}."
        stiffness = {t: getattr(spec.springs, t).stiffness for t in SPRING_TYPES
                     if f"{prefix}springs.{t}.stiffness" in values}
        damping = {t: getattr(spec.springs, t).damping for t in SPRING_TYPES
                   if f"{prefix}springs.{t}.damping" in values}
        try:
            self.sim.set_material(stiffness=stiffness or None, damping=damping or None,
                                  mass=spec.particle_mass if f"{prefix}mass" in values else None,
                                  body=body)
        except (TypeError, ValueError):
            return False
        self.scene = scene
        self.divergence = None
        return True

    # --- the selected body ------------------------------------------------------------
    def body_names(self) -> list[str]:
        """A label per body of the scene, in order (the material panel's body list)."""
        return body_names(self.scene)

    def select_body(self, index: int) -> str:
        """Make body ``index`` the one the panels edit; a message for the status bar."""
        names = self.body_names()
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < len(names):
            raise ValueError(f"body: must be an integer in [0, {len(names) - 1}] (got {index!r})")
        self.selected_body = int(index)
        return f"editing body {names[self.selected_body]}"

    def body_of_particle(self, particle: int) -> int:
        """The body a particle belongs to (``model.body``; 0 in a model of one body)."""
        body = getattr(self.model, "body", None)
        return 0 if body is None else int(body[int(particle)])

    @property
    def body_spec(self):
        """The selected body's scene spec."""
        return scene_bodies(self.scene)[self.selected_body]

    @property
    def body_info(self):
        """The selected body's ``BodyInfo`` in the running model (None in an old model)."""
        infos = getattr(self.model, "bodies", None)
        return infos[self.selected_body] if infos else None

    def change_body(self, values: dict) -> str:
        """``change`` with keys relative to the selected body (``mass``, ``n``,
        ``springs.shear.stiffness``, ...): only that body's constants change."""
        return self.change(body_keys(self.scene, self.selected_body, values))

    def refine_body(self, n: int) -> str:
        """Give the selected body ``n`` particles along its longest edge (a cube's n; a
        ball's or mesh's spacing): a new model, run reset."""
        return self.change_body(refine_values(self.body_spec, self.body_info, int(n)))

    def _set_pins(self, scene) -> None:
        wanted = set(scene.body.pinned or ())
        current = set(self.sim.pinned)
        if current - wanted:
            self.sim.unpin(sorted(current - wanted))
        if wanted - current:
            self.sim.pin(sorted(wanted - current))
        self.scene = scene

    @property
    def model(self):
        """The running model (a live material change replaces it with one of the same
        particles and springs; a rebuild comes with a new ``sim``)."""
        return self.sim.model

    @property
    def material_changes(self) -> list:
        """Simulated times (s) of the live material changes since t = 0 (the plot marks them)."""
        return self.sim.material_changes

    # --- the user's hand (the window turns mouse events into these) ------------------------
    def grab(self, particle: int, target) -> None:
        """Take hold of ``particle`` with the hand at ``target`` (m); see ``Simulation.grab``."""
        if self.sim.release_time is not None:
            self.release()  # a throw still following through lets go now
        self.sim.grab(particle, target)
        self.recorder.add(self.sim.time, "grab", particle=particle, target=target)

    def move_grab(self, target, velocity=(0.0, 0.0, 0.0), glide: float | None = None) -> None:
        """Move the hand to ``target`` (m), moving at ``velocity`` (m/s, the mouse's) for
        ``glide`` s (None: until the next move); see ``Simulation.move_grab``."""
        if self.sim.grabbed is None:
            return
        self.sim.move_grab(target, velocity, glide)
        self.recorder.add(self.sim.time, "drag", target=target, velocity=velocity, glide=glide)

    def release(self, after: float = 0.0) -> None:
        """Let go (the particle keeps its velocity: a throw), ``after`` s of simulated time
        from now (see ``Simulation.release``).  Recorded at the time it takes effect."""
        if self.sim.grabbed is None:
            return
        if self.sim.release_time is not None:
            self.recorder.drop_last("release")  # scheduled, now replaced
        self.sim.release(after)
        when = self.sim.release_time if self.sim.release_time is not None else self.sim.time
        self.recorder.add(when, "release")

    def toggle_pin(self, particle: int) -> bool:
        """Pin ``particle`` or unpin it if it was; True if it is pinned now.  The pins are
        scene data: saving the scene keeps them."""
        pinned = set(self.sim.pinned)
        now = particle not in pinned
        pinned.symmetric_difference_update({int(particle)})
        self._set_pins(self.scene.with_values({"body.pinned": sorted(pinned)}))
        self.recorder.add(self.sim.time, "pin" if now else "unpin", particle=particle)
        return now

    def interaction_script(self):
        """What the hand did since t = 0, as an ``InteractionScript`` (File > Save interaction)."""
        return self.recorder.script()

    def set_terrain(self, name: str) -> str:
        return self.change({"colliders": [] if name == "none" else [{"type": name}]})

    def set_all_springs(self, stiffness: float | None = None, damping: float | None = None) -> str:
        """One K (N/m) and/or D (N s/m) for every spring type, as the template's panel did."""
        values = {}
        for kind in ("structural", "shear", "bending"):
            if stiffness is not None:
                values[f"springs.{kind}.stiffness"] = float(stiffness)
            if damping is not None:
                values[f"springs.{kind}.damping"] = float(damping)
        return self.change(values)

    # --- run control ----------------------------------------------------------------
    def play(self) -> None:
        if self.divergence is None:
            self.running = True
            self._last_frame_wall = None

    def pause(self) -> None:
        self.running = False
        self._rate_window.clear()

    def toggle(self) -> bool:
        self.pause() if self.running else self.play()
        return self.running

    def reset(self) -> None:
        """Back to the scene's initial state at t = 0 (same model, material as now)."""
        self.sim.reset()
        self._restart()

    def apply_suggested_dt(self) -> str:
        """Take the core's suggested stable dt after a divergence, restart and run."""
        if self.divergence is None:
            dt = self.sim.suggested_dt()
        else:
            dt = self.divergence.suggested_dt
        self.change({"solver.dt": float(dt)})
        self.reset()
        self.play()
        return f"dt = {dt:.4g} s (suggested stable step): run reset to t = 0 and playing"

    def apply_display_step(self) -> str:
        """dt = DISPLAY_STEP, one step per frame of a 60 Hz display, applied live (the run
        goes on)."""
        self.change({"solver.dt": DISPLAY_STEP})
        return (f"dt = {DISPLAY_STEP * 1e3:.3g} ms: one {self.sim.integrator_name} step per "
                "60 Hz frame")

    def frame_steps(self, wall_elapsed: float | None = None) -> int:
        """How many steps the next frame takes (see the class docstring)."""
        if not self.realtime:
            return max(1, int(self.steps_per_frame))
        elapsed = self.frame_interval if wall_elapsed is None else wall_elapsed
        self._debt += min(max(elapsed, 0.0), MAX_CATCH_UP)
        dt = self.sim.dt
        steps = int(math.floor(self._debt / dt + 1e-9))
        # when drawing is slow (software OpenGL), stepping may use up to half of the
        # measured frame period: the real-time factor holds up and the frame rate stays bounded
        budget = max(self.step_budget, min(0.5 * elapsed, MAX_STEP_BUDGET))
        cap = self.max_steps_in_budget(budget)
        if steps > cap:
            steps, self._debt = cap, 0.0  # behind real time: drop the debt, do not snowball
        else:
            self._debt -= steps * dt
        return steps

    def max_steps_in_budget(self, budget: float | None = None) -> int:
        """Steps whose measured cost fits in ``budget`` s (default ``step_budget``)."""
        budget = self.step_budget if budget is None else budget
        if self.seconds_per_step is None:
            return 1  # first frame: measure one step before trusting a budget
        if self.seconds_per_step <= 0.0:
            return 1_000_000  # below the clock's resolution
        return max(1, int(budget / self.seconds_per_step))

    def advance_frame(self) -> int:
        """One displayed frame while playing: step and sample energy; the steps taken."""
        if not self.running:
            return 0
        now = self.clock()
        elapsed = None if self._last_frame_wall is None else now - self._last_frame_wall
        self._last_frame_wall = now
        return self._run(self.frame_steps(elapsed))

    def step_frame(self) -> int:
        """One frame's worth of steps while paused (the step button): the steps taken."""
        self.pause()
        steps = self.steps_per_frame if not self.realtime else max(
            1, int(round(self.frame_interval / self.sim.dt)))
        return self._run(int(steps))

    def _run(self, steps: int) -> int:
        if steps <= 0 or self.divergence is not None:
            return 0
        before = self.sim.steps
        start = self.clock()
        # step in chunks of about ENERGY_INTERVAL so the energy curve is resolved even when a
        # slow frame takes hundreds of steps (one sample costs ~0.1 ms)
        chunk = max(1, int(round(ENERGY_INTERVAL / self.sim.dt)))
        try:
            remaining = steps
            while remaining > 0:
                n = min(chunk, remaining)
                self.sim.step(n)
                remaining -= n
                if remaining > 0:
                    self._sample_energy()
        except SimulationDiverged as exc:
            self.divergence = exc  # the core kept the last finite state: show that one
            self.running = False
        done = self.sim.steps - before
        wall = self.clock() - start
        if done:
            per_step = wall / done
            previous = self.seconds_per_step
            # falls at once (the first step pays for loading compiled kernels), rises halfway
            # per frame (a switch to an implicit integrator costs one slow frame, not a stall)
            self.seconds_per_step = per_step if previous is None or per_step < previous else (
                0.5 * (previous + per_step))
        self._rate_window.append((self.clock(), self.sim.time))
        self._sample_energy()
        return done

    def _sample_energy(self) -> None:
        self.history.append(self.sim.time, self.sim.energies())

    # --- read-outs --------------------------------------------------------------------
    @property
    def time(self) -> float:
        return self.sim.time

    @property
    def state(self):
        return self.sim.state

    @property
    def threads(self) -> int:
        """The threads a step uses (one for a small model; ``core.parallel``)."""
        return self.sim.threads_in_use

    def realtime_factor(self) -> float | None:
        """Simulated seconds per wall second over the last frames (None when idle)."""
        if not self.running or len(self._rate_window) < 2:
            return None
        (w0, t0), (w1, t1) = self._rate_window[0], self._rate_window[-1]
        return (t1 - t0) / (w1 - w0) if w1 > w0 else None

    def stable_dt_limit(self) -> float:
        return self.sim.stable_dt_limit()

    def suggested_dt(self) -> float:
        return self.sim.suggested_dt()


def _body_material(values: dict) -> int | None:
    """The body index where every key is one body's live material key
    (``bodies.<i>.mass``, ``bodies.<i>.springs.<type>.<stiffness|damping>``), else None."""
    bodies = set()
    for key in values:
        parts = key.split(".")
        if len(parts) < 3 or parts[0] != "bodies" or not parts[1].isdigit():
            return None
        rest = ".".join(parts[2:])
        if rest != "mass" and rest not in MATERIAL_KEYS:
            return None
        bodies.add(int(parts[1]))
    return bodies.pop() if len(bodies) == 1 else None


def _describe(values: dict) -> str:
    parts = []
    for key, value in values.items():
        if key == "colliders":
            names = [c["type"] for c in value] or ["none"]
            parts.append(f"terrain {', '.join(names)}")
        elif isinstance(value, float):
            parts.append(f"{key} = {value:g}")
        else:
            parts.append(f"{key} = {value}")
    if len(parts) > 3:
        parts = parts[:2] + [f"... ({len(values)} values)"]
    return "; ".join(parts)
