"""Backward (implicit) Euler by Newton's method on the incremental potential.

One step minimises E(x) (``implicit_terms``) subject to contact: Newton directions from
the spring-block Hessian by filtered PCG (``pcg``, ``coarse_level``), a backtracking line
search that makes every iteration decrease E, and the contact active set
(``implicit_contacts``) found in single-iteration rounds and then held while the final
solve converges.  Contact is resolved inside the solve because projecting particles out
after a large step loads the springs above them.  A step whose solve does not converge
is retried in halved substeps.  The maths, and the measurements behind every constant
below: docs/implicit-solver.md.  With ``collider_contact="barrier"`` collider contact is
instead a barrier term of E (``collider_barrier``) and the step is one Newton loop
(``_solve``); opt-in, measured in docs/implicit-contact.md, section 8.  The drawn surface of
sphere and mesh bodies meets the colliders through contact springs of its vertices in E
(``surface_contact.SurfacePenalty``), in either mode.
"""
from __future__ import annotations

import numpy as np

from .coarse_level import CoarseLevel
from .collider_barrier import ColliderBarrier
from .errors import StepNotConverged
from .implicit_body_contacts import MAX_FRICTION_LAGS, BodyContacts, has_body_contact, pair_matrix
from .implicit_contacts import STICK, ActiveSet
from .implicit_terms import potential, potential_and_gradient, spring_directions, spring_hessian_blocks
from .model import State
from .multilevel import Multilevel
from .parallel import dot_product as dot
from .pcg import NO_COARSE_LEVEL, NO_PAIRS, FilteredPCG
from .pins import Pins
from .scene import COARSE_LEVELS, COARSE_MIN_PARTICLES, COARSE_STIFFNESS_RATIO
from .sparsity import hessian_matrix
from . import surface_contact

_ARMIJO = 1e-4             # sufficient-decrease constant of the line search
_MAX_BACKTRACKS = 30
_MAX_EXPANSION = 16.0       # longest step, in clamped Newton steps, the line search tries
#: active-set revision rounds per step (docs/implicit-solver.md, section 4)
_MAX_CONTACT_ROUNDS = 3
#: the last revision sticks a sliding contact only where friction could stop it within
#: this fraction of the Coulomb cone (sticking the whole cone at once overloads neighbours)
_LAST_REVISION_STICK_WITHIN = 0.5
_ROUND_NEWTON_ITERATIONS = 1  # per active-set round
#: Newton tolerance of the active-set rounds, as a multiple of the final one
_ROUND_TOLERANCE_FACTOR = 100.0
#: relative CG tolerance of a round's solve, as a multiple of the final one
_ROUND_CG_TOLERANCE_FACTOR = 30.0
#: a final solve whose residual exceeds this many Newton tolerances still solves at the
#: rounds' looser CG tolerance (inexact Newton)
_LOOSE_SOLVE_RESIDUAL = 3000.0
_MAX_CG_ITERATIONS = 1000
_MAX_CONE_SOLVES = 4      # solves after the last revision that bring friction into the cone
_MAX_EARLY_CONES = 4      # cone enforcements inside the final solves, before they converge
#: s: below this step the Newton tolerance shrinks as (dt / NEWTON_TOLERANCE_STEP)^2, with
#: backward Euler's own error per step (docs/implicit-solver.md, section 1)
NEWTON_TOLERANCE_STEP = 1e-3
#: halvings a step that does not converge is retried with (down to dt / 2^10)
MAX_HALVINGS = 10
#: the residual (m/s) cannot be resolved below the rounding of x - xhat over h: this many
#: machine epsilons of the largest coordinate, per step
_ROUNDING_FLOOR = 64.0
#: how collider contact enters the solve: the active set (``implicit_contacts``), or barrier
#: and lagged friction terms of E (``collider_barrier``, docs/implicit-contact.md, section 8)
COLLIDER_CONTACTS = ("active-set", "barrier")
# "auto" adds the coarse level to block Jacobi where a step's h^2 k / m exceeds
# COARSE_STIFFNESS_RATIO on a body of at least COARSE_MIN_PARTICLES (both in ``scene``;
# why those values: docs/implicit-solver.md, section 3)

def _joined(four, eight):
    """Pairs of four particles and pairs of eight (a drawn vertex's cell) as one list of
    eight: the four-particle pairs padded with weight-0 columns."""
    ends, weights, blocks = four
    pad = np.zeros((len(ends), 4))
    return (np.concatenate((np.concatenate((ends, ends), axis=1), eight[0])),
            np.concatenate((np.concatenate((weights, pad), axis=1), eight[1])),
            np.concatenate((blocks, eight[2])))


class ImplicitEuler:
    """Backward Euler, order 1, unconditionally stable for the linearised springs.

    newton_tolerance: m/s; Newton stops when no particle's unbalanced momentum per mass
    (its backward Euler residual) exceeds it, at steps of NEWTON_TOLERANCE_STEP and
    longer; below that the tolerance shrinks as dt^2, with backward Euler's own error per
    step (``step_tolerance``).  max_newton_iterations caps the iterations per solve; a
    step whose solve does not converge is not kept but retried as two steps of half the
    dt, halving down to dt / 2^MAX_HALVINGS (``last_step["substeps"]``), and only if that
    fails raises ``StepNotConverged``.
    cg_tolerance: relative (preconditioned) residual of each linear solve.
    linearized: a single Newton iteration per active-set round; without contact this
    is exactly Baraff & Witkin's linearised step.
    coarse_level: "auto", "on", "off" or "multilevel": whether CG's block-Jacobi
    preconditioner gets the two-level coarse correction (``coarse_level``) or the
    multilevel one (``multilevel``: a V-cycle over the lattice hierarchy, opt-in, see
    docs/implicit-solver.md); "auto" adds the two-level one where it pays: a
    step's stiffness ratio h^2 k / m above COARSE_STIFFNESS_RATIO on a body of at least
    COARSE_MIN_PARTICLES.
    collider_contact: "active-set" (the default) keeps each contacting particle on the
    collider as a constraint of the solve; "barrier" makes collider contact a log barrier
    and lagged friction in E, as body contact is (``collider_barrier``), with one Newton
    loop and no active set; opt-in until it meets the guard tests and the speed budget
    (docs/implicit-contact.md, section 8).
    """

    name = "implicit-euler"
    order = 1

    def __init__(self, model, newton_tolerance: float = 1e-4, max_newton_iterations: int = 50,
                 cg_tolerance: float = 1e-3, linearized: bool = False, coarse_level: str = "auto", *,
                 collider_contact: str = "active-set"):
        if coarse_level not in COARSE_LEVELS:
            raise ValueError(f"coarse_level: must be one of {', '.join(COARSE_LEVELS)} (got {coarse_level!r})")
        if collider_contact not in COLLIDER_CONTACTS:
            raise ValueError(f"collider_contact: must be one of {', '.join(COLLIDER_CONTACTS)} "
                             f"(got {collider_contact!r})")
        self.collider_contact = collider_contact
        self.model = model
        self.coarse_level = coarse_level
        self.newton_tolerance = newton_tolerance
        self.max_newton_iterations = max_newton_iterations
        self.cg_tolerance = cg_tolerance
        self.linearized = linearized
        n, s = model.num_particles, model.num_springs
        self._blocks = np.zeros((s, 6))    # H_s per spring (see implicit_terms)
        self._diagonal = np.zeros((n, 6))  # per-particle diagonal blocks (preconditioner)
        self._u0 = np.zeros((s, 3))
        self._grad = np.zeros((n, 3))
        self._trial_grad = np.zeros((n, 3))
        self._direction = np.zeros((n, 3))
        self._rhs = np.zeros((n, 3))
        self._before = np.zeros((n, 3))
        self._friction_before = np.zeros((n, 3))
        self._friction_delta = np.zeros((n, 3))
        self.contacts = ActiveSet(model)
        self._pcg = FilteredPCG(model)
        # contact between bodies: barrier and lagged friction terms of E (implicit_body_contacts)
        self._bodies = BodyContacts(model) if has_body_contact(model) else None
        # contact with the colliders as barrier and lagged friction terms of E (collider_barrier)
        barrier = collider_contact == "barrier"
        self._barrier = barrier
        self._colliders = ColliderBarrier(model) if (model.colliders and barrier) else None
        self._pairs = NO_PAIRS  # their Hessian terms at the last _assemble
        # collider contact on the drawn surfaces of sphere and mesh bodies: contact springs of
        # their penetrating vertices, a term of E (``surface_contact``; None without one)
        surface = surface_contact.for_model(model)
        self.surface = None if surface is None else surface_contact.SurfacePenalty(model, surface)
        self._x0 = None
        # the user's hand (``Simulation.grab``/``pin``): the grab spring is a term of E, pins
        # are filtered degrees of freedom like sticking contacts
        self.grab = None
        self._pins = None
        self.pins = Pins(n)
        self._hessian_mass = np.zeros(n)  # H's isotropic diagonal: m, plus h^2 k + h c where grabbed
        self._constrained = np.zeros(n, dtype=np.int8)  # the PCG filter: contacts and pins
        stiffness = np.bincount(model.spring_ends.ravel(), np.repeat(model.spring_stiffness, 2),
                                minlength=n)
        self._stiffness_per_mass = float(np.max(stiffness / model.mass, initial=0.0))  # 1/s^2
        self._coarse = None        # CoarseLevel, built on first use
        self._coarse_step = False  # this step's coarse matrix is built (once per step)
        self._last_output = None
        self._correction = None
        self._early_cones = 0
        # unconverged_steps: solves that missed the tolerance (none is kept: each is retried
        # in halves); split_steps: steps of dt taken that way; substeps: the halves they took
        self.counters = {"newton_iterations": 0, "cg_iterations": 0, "unconverged_steps": 0,
                         "split_steps": 0, "substeps": 0,
                         "clamped_solves": 0, "line_search_backtracks": 0,
                         "line_search_expansions": 0, "contact_rounds": 0, "contact_changes": 0,
                         "coarse_level_steps": 0}
        self.last_step = {}

    @property
    def pins(self) -> Pins:
        return self._pins

    @pins.setter
    def pins(self, pins: Pins) -> None:
        self._pins = pins
        self.contacts.fixed = pins.mask  # shared: pin/unpin update it in place

    def _filter_mode(self):
        """The PCG filter's modes: the contacts', with every pinned particle sticking."""
        if not self._pins:
            return self.contacts.mode
        np.copyto(self._constrained, self.contacts.mode)
        self._constrained[self._pins.index] = STICK
        return self._constrained

    def _mass_diagonal(self, h):
        """H's isotropic diagonal: the masses, plus the grab's h^2 k + h c at its particle."""
        if self.grab is None:
            return self.model.mass
        np.copyto(self._hessian_mass, self.model.mass)
        self._hessian_mass[self.grab.particle] += self.grab.incremental_hessian(h)
        return self._hessian_mass

    # --- E and its derivatives -------------------------------------------------------
    def _args(self):
        m = self.model
        return m.mass, m.spring_ends, m.rest_length, m.spring_stiffness, m.spring_damping

    def _objective(self, x, x0, xhat, h, grad):
        mass, ends, rest, k, d = self._args()
        energy = potential_and_gradient(x, x0, xhat, mass, ends, rest, k, d, self._u0, h, grad)
        grad += self.contacts.friction
        if self.grab is not None:
            energy += self.grab.add_incremental(x, x0, h, grad)
        if self._bodies is not None:
            energy += self._bodies.add_energy(x, x0, grad)
        if self._colliders is not None:
            energy += self._colliders.add_energy(x, x0, grad)
        if self.surface is not None:
            energy += self.surface.add_energy(x, x0, grad)
        self._pins.zero_rows(grad)  # pinned: no degree of freedom, no residual
        return energy + dot(self.contacts.friction, x)

    def _objective_value(self, x, x0, xhat, h):
        mass, ends, rest, k, d = self._args()
        grab = 0.0 if self.grab is None else self.grab.incremental_value(x, x0, h)
        bodies = 0.0 if self._bodies is None else self._bodies.energy(x, x0)
        if self._colliders is not None:
            bodies += self._colliders.energy(x, x0)
            if not np.isfinite(bodies):
                return bodies
        if self.surface is not None:
            bodies += self.surface.energy(x, x0)
        return (potential(x, x0, xhat, mass, ends, rest, k, d, self._u0, h)
                + dot(self.contacts.friction, x) + grab + bodies)

    def _assemble(self, x, h, clamp):
        mass, ends, rest, k, d = self._args()
        spring_hessian_blocks(x, mass, ends, rest, k, d, self._u0, h, clamp, self._blocks, self._diagonal)
        if self.grab is not None:
            self._diagonal[self.grab.particle, [0, 3, 5]] += self.grab.incremental_hessian(h)
        if self._bodies is not None:
            self._pairs = self._bodies.assemble(x, self._x0, self._diagonal)
        if self._colliders is not None:
            pairs = self._colliders.assemble(x, self._x0, self._diagonal)
            if self._bodies is not None:
                pairs = tuple(np.concatenate((a, b)) for a, b in zip(self._pairs, pairs))
            self._pairs = pairs
        if self.surface is not None:
            pairs = self.surface.pairs(self._diagonal)
            if self._bodies is not None or self._colliders is not None:
                pairs = _joined(self._pairs, pairs)
            self._pairs = pairs

    def hessian(self, x, h, clamp=True):
        """The Hessian of E at x as a (3N, 3N) SciPy BSR matrix (the solver itself keeps it
        as per-spring blocks and never forms this); pins are not applied here (the solve
        filters their rows and columns)."""
        self._assemble(x, h, clamp)
        matrix = hessian_matrix(self.model.spring_ends, self._blocks, self._mass_diagonal(h))
        if (self._bodies is not None or self._colliders is not None or self.surface is not None) \
                and len(self._pairs[0]):
            # body contact's pairs, as evaluated at the last E(x) (``_objective``)
            matrix = matrix + pair_matrix(*self._pairs, self.model.num_particles)
        return matrix

    # --- the step ----------------------------------------------------------------------
    def step_tolerance(self, dt: float) -> float:
        """The Newton tolerance (m/s) of a step of dt: newton_tolerance at steps of
        NEWTON_TOLERANCE_STEP and above, shrinking as dt^2 below it."""
        return self.newton_tolerance * min(1.0, (dt / NEWTON_TOLERANCE_STEP) ** 2)

    def step(self, state: State, dt: float) -> State:
        """One backward Euler step of dt from ``state``, or, where its solve does not
        converge, as many halved substeps as converge; either way one step of dt."""
        tolerance = self.step_tolerance(dt)
        new = self._solve(state, dt, tolerance)
        substeps = 1
        if not (self.last_step["converged"] or self.linearized):
            # not kept: a shorter step is nearer its prediction and better conditioned
            self.counters["unconverged_steps"] += 1  # solves not kept
            new, substeps = self._halves(state, dt, tolerance, 1)
            self.counters["split_steps"] += 1
            self.counters["substeps"] += substeps
        self.last_step["substeps"] = substeps
        if self.surface is not None:
            # the drawn vertices' contact springs carry no friction in E: Coulomb on their
            # impulse over the step, after the solve (it only takes kinetic energy out)
            self.surface.apply_friction(state.x, new.x, new.v, dt)
            self._pins.hold(new.x, new.v, state.x)
        self._last_output = State(new.x, new.v, state.t + dt)
        return self._last_output

    def _halves(self, state, dt, tolerance, depth):
        """Two converged steps of dt / 2 from state (each split again where it does not
        converge, down to MAX_HALVINGS halvings of the user's step), and how many substeps
        they took."""
        h = 0.5 * dt
        taken = 0
        for _ in range(2):
            start = state
            state = self._solve(start, h, tolerance)
            if self.last_step["converged"]:
                taken += 1
                continue
            self.counters["unconverged_steps"] += 1  # solves not kept
            if depth >= MAX_HALVINGS:
                raise StepNotConverged(
                    f"Newton did not meet its tolerance ({tolerance:.3g} m/s) within "
                    f"{self.max_newton_iterations} iterations, neither at dt = {h * 2 ** depth:g} s "
                    f"nor in substeps halved down to {h:.3g} s (residual "
                    f"{self.last_step['residual']:.3g} m/s at t = {start.t:.4f} s); raise "
                    f"solver.max_newton_iterations or solver.newton_tolerance")
            state, more = self._halves(start, h, tolerance, depth + 1)
            taken += more
        return state, taken

    def _solve(self, state: State, dt: float, tolerance: float) -> State:
        if not self._barrier:
            return self._solve_active_set(state, dt, tolerance)
        m = self.model
        h = dt
        # the residual cannot be resolved below the rounding of x - xhat over h
        scale = float(np.max(np.abs(state.x), initial=1.0))
        floor = _ROUNDING_FLOOR * np.finfo(float).eps * scale / h
        tolerance = self._tolerance = max(tolerance, floor)
        x0, v0 = state.x, state.v
        spring_directions(x0, m.spring_ends, self._u0)
        xhat = x0 + h * v0 + (h * h) * m.gravity
        # Newton starts at the inertial prediction xhat (exactly the answer for a relaxed
        # body in free flight), cut back where it would reach a collider or cross a body;
        # the linearised step starts at x0, where its first iteration is Baraff & Witkin's
        x = x0.copy() if self.linearized else xhat.copy()
        if self._colliders is not None and not self.linearized and (
                self._correction is not None and state is self._last_output):
            # plus the last step's correction: what held a resting body up last step holds
            # it now (from xhat alone each resting particle started inside the plane and was
            # cut back to a tenth of its gap, and climbed back in iterations a step at rest)
            x += self._correction
        self._pins.place(x, x0)  # a pinned particle starts (and stays) at x0
        self._x0 = x0
        if self._colliders is not None:
            x = self._colliders.begin_step(x0, x, h, self._pins.index)
        if self._bodies is not None:
            x = self._bodies.begin_step(x0, x, h)
        grad = self._grad
        direction = self._direction
        if self.linearized:
            direction[:] = h * v0
        elif self._correction is not None and state is self._last_output:
            direction[:] = self._correction  # last step's correction to the prediction
        else:
            direction[:] = 0.0
        newton = cg = backtracks = expansions = lags = 0
        self._coarse_step = False
        energy = self._objective(x, x0, xhat, h, grad)
        residual = self.contacts.residual_speed(grad, h)
        while True:
            converged = residual < tolerance and not self.linearized
            while not converged and newton < self.max_newton_iterations:
                direction, iterations, clamped = self._newton_direction(x, h, grad, direction, tolerance)
                cg += iterations
                newton += 1
                slope = dot(grad, direction)
                alpha = min(1.0, self._step_limit(x, direction, clamped))
                if self._colliders is not None:
                    self._colliders.aim(x, direction)
                accepted = with_gradient = False
                if slope < 0.0:
                    # the first trial is almost always taken: evaluate it with its gradient
                    trial = self._trial(x, direction, alpha)
                    trial_energy = self._objective(trial, x0, xhat, h, self._trial_grad)
                    with_gradient = True
                    # near the solution E's decrease falls below its own rounding and the
                    # Armijo test can no longer tell: the step is then taken, and the
                    # residual decides whether the solve has converged
                    unresolved = -slope <= _ROUNDING_FLOOR * np.finfo(float).eps * abs(energy)
                    for _ in range(_MAX_BACKTRACKS):
                        if np.isfinite(trial_energy) and (
                                trial_energy <= energy + _ARMIJO * alpha * slope or unresolved):
                            accepted = True
                            break
                        alpha *= 0.5
                        backtracks += 1
                        with_gradient = False
                        trial = self._trial(x, direction, alpha)
                        trial_energy = self._objective_value(trial, x0, xhat, h)
                    if accepted and alpha == 1.0 and clamped:
                        # the clamped Hessian overstates the curvature where springs buckle,
                        # so its step falls short there: go on while E keeps falling
                        limit = self._step_limit(x, direction, True)
                        while alpha < _MAX_EXPANSION and 2.0 * alpha <= limit:
                            longer = self._trial(x, direction, 2.0 * alpha)
                            longer_energy = self._objective_value(longer, x0, xhat, h)
                            if not longer_energy < trial_energy:
                                break
                            alpha *= 2.0
                            trial, trial_energy = longer, longer_energy
                            expansions += 1
                            with_gradient = False
                if accepted:
                    x = trial
                    if with_gradient:
                        energy = trial_energy
                        # swap the buffers (the step keeps using the local name ``grad``)
                        self._grad, self._trial_grad = self._trial_grad, self._grad
                        grad = self._grad
                    else:
                        energy = self._objective(x, x0, xhat, h, grad)
                    residual = self.contacts.residual_speed(grad, h)
                # the residual alone: a short update (a line search cut back) is no proof
                # of convergence, and stopping on it left residuals 1700x the tolerance
                converged = residual < tolerance
                if not accepted or self.linearized:
                    break
                # Newton's corrections shrink fast, so the last one is a poor start for the
                # next solve (its residual can exceed the right-hand side): start from zero
                direction[:] = 0.0
            # Coulomb's law with a normal force that is itself solved for: lag the friction
            # from the converged solve and solve again while that changes the loads
            if converged and not self.linearized and lags < MAX_FRICTION_LAGS and self._relag(x):
                lags += 1
                energy = self._objective(x, x0, xhat, h, grad)
                residual = self.contacts.residual_speed(grad, h)
                continue
            break

        if self._bodies is not None and not (m.colliders or self._pins or self.grab is not None):
            # E is exactly quadratic along a rigid translation (every other term depends on
            # relative positions): its exact minimiser there removes the solve's residual
            # momentum, which CG leaves at the tolerance, so the bodies conserve momentum
            x = x - (m.mass @ (x - xhat)) / m.mass.sum()
        self._correction = x - xhat
        v = (x - x0) / h
        contacts = 0
        if self._colliders is not None:
            contacts += self._colliders.apply_restitution(x, v0, v)
        if self._bodies is not None:
            contacts += self._bodies.apply_restitution(x, v0, v)

        self.counters["newton_iterations"] += newton
        self.counters["cg_iterations"] += cg
        self.counters["line_search_backtracks"] += backtracks
        self.counters["line_search_expansions"] += expansions
        self.counters["contact_rounds"] += 1
        self.counters["contact_changes"] += lags
        self.counters["coarse_level_steps"] += int(self._coarse_step)
        self.last_step = {"newton_iterations": newton, "cg_iterations": cg,
                          "converged": bool(converged and residual < tolerance),
                          "residual": residual, "contacts": contacts, "rounds": 1,
                          "contact_changes": lags}
        self._last_output = State(x, v, state.t + dt)
        return self._last_output

    def _trial(self, x, direction, alpha):
        """The line search's point alpha along direction (``ColliderBarrier.trial``)."""
        if self._colliders is None:
            return x + alpha * direction
        return self._colliders.trial(x, direction, alpha)

    def _relag(self, x) -> bool:
        """Friction (with the colliders and between bodies) lagged from the solve x; True
        where that changed it enough to solve again."""
        changed = self._colliders is not None and self._colliders.relag(x)
        if self._bodies is not None:
            self._bodies.lags = 0  # the step's cap is counted here
            changed = self._bodies.relag(x) or changed
        return changed

    def _solve_active_set(self, state: State, dt: float, tolerance: float) -> State:
        m = self.model
        h = dt
        # the residual cannot be resolved below the rounding of x - xhat over h
        scale = float(np.max(np.abs(state.x), initial=1.0))
        floor = _ROUNDING_FLOOR * np.finfo(float).eps * scale / h
        self._tolerance = max(tolerance, floor)
        x0, v0 = state.x, state.v
        if state is not self._last_output:
            self.contacts.reset()  # the contacts carried over belong to another state
        spring_directions(x0, m.spring_ends, self._u0)
        xhat = x0 + h * v0 + (h * h) * m.gravity
        if m.colliders:
            warm = self._correction is not None and state is self._last_output
            self.contacts.seed(x0, v0, xhat, h, self._correction if warm else None)

        # Newton starts at x0, where its first step is Baraff & Witkin's linearised one;
        # a full solve starts at the inertial prediction xhat, which is nearer the answer
        # (exactly it for a relaxed body in free flight, which then costs no iteration).
        # Starting at xhat plus the last step's correction instead, or at whichever of the
        # two has the lower E, cost more: landing n = 10 2.63 -> 2.68 and n = 20 4.23 -> 4.48-4.53
        # Newton iterations per step (the contact rounds, not the start, set the count)
        x = x0.copy() if self.linearized else xhat.copy()
        self._pins.place(x, x0)  # a pinned particle starts (and stays) at x0
        self._x0 = x0
        if self._bodies is not None:
            x = self._bodies.begin_step(x0, x, h)  # cut back where it would cross a body
        grad = self._grad
        direction = self._direction
        if self.linearized:
            direction[:] = h * v0
        elif self._correction is not None and state is self._last_output:
            direction[:] = self._correction  # last step's correction to the prediction
        else:
            direction[:] = 0.0
        newton = cg = backtracks = rounds = cone_solves = expansions = 0
        changes = 0  # contact set or friction changed and the solve went on
        self._coarse_step = False
        self._early_cones = 0
        # active-set rounds only have to find which contacts hold, so each is one Newton
        # iteration at a looser tolerance; the last solve, with the contact set fixed,
        # meets the user's.  (Converging each round to ten times the tolerance instead
        # cost 1.35x the Newton iterations at n = 10 and 1.9x at n = 30.)
        final_round = not m.colliders
        energy = None
        while True:
            if energy is None:
                if self.contacts.any():
                    self.contacts.project(x)
                energy = self._objective(x, x0, xhat, h, grad)
            else:
                energy = self._refresh(x, x0, xhat, h, grad, energy)  # after a revision or cone change
            # the contact modes hold for the whole round: only a revision changes them
            curved = self.contacts.curved_sliding()
            tolerance = self._tolerance * (1.0 if final_round else _ROUND_TOLERANCE_FACTOR)
            residual = self.contacts.residual_speed(grad, h)
            converged = residual < tolerance and not self.linearized
            round_newton = 0
            while (not converged and newton < self.max_newton_iterations
                   and (final_round or round_newton < _ROUND_NEWTON_ITERATIONS)):
                round_newton += 1
                precise = final_round and residual < _LOOSE_SOLVE_RESIDUAL * tolerance
                direction, iterations, clamped = self._newton_direction(x, h, grad, direction, tolerance,
                                                                         precise)
                cg += iterations
                newton += 1
                slope = dot(grad, direction)
                limit = self._step_limit(x, direction, clamped)
                alpha = min(1.0, limit)
                accepted = False
                if slope < 0.0:
                    # the full step is almost always taken: evaluate it with its gradient,
                    # so that the accepted point needs no second pass
                    trial = self._feasible(x + alpha * direction, x0)
                    trial_energy = self._objective(trial, x0, xhat, h, self._trial_grad)
                    # near the solution E's decrease falls below its own rounding and the
                    # Armijo test can no longer tell: Newton's full step is then taken, and
                    # the residual decides whether the solve has converged
                    unresolved = -slope <= _ROUNDING_FLOOR * np.finfo(float).eps * abs(energy)
                    for _ in range(_MAX_BACKTRACKS):
                        if trial_energy <= energy + _ARMIJO * alpha * slope or unresolved:
                            accepted = True
                            break
                        alpha *= 0.5
                        backtracks += 1
                        trial = self._feasible(x + alpha * direction, x0)
                        trial_energy = self._objective_value(trial, x0, xhat, h)
                    if accepted and alpha == 1.0 and clamped:
                        # the clamped Hessian overstates the curvature where springs buckle,
                        # so its step falls short there: go on while E keeps falling
                        while alpha < _MAX_EXPANSION and 2.0 * alpha <= limit:
                            longer = self._feasible(x + (2.0 * alpha) * direction, x0)
                            longer_energy = self._objective_value(longer, x0, xhat, h)
                            if longer_energy >= trial_energy:
                                break
                            alpha *= 2.0
                            trial, trial_energy = longer, longer_energy
                            expansions += 1
                if accepted:
                    x = trial
                    if alpha == 1.0 and not curved:
                        energy = trial_energy
                        # swap the buffers (the step keeps using the local name ``grad``)
                        self._grad, self._trial_grad = self._trial_grad, self._grad
                        grad = self._grad
                    else:
                        if curved:
                            self.contacts.project(x)  # back onto the curved surface the step left tangentially
                        energy = self._objective(x, x0, xhat, h, grad)
                    residual = self.contacts.residual_speed(grad, h)
                    changed = False
                    if m.colliders:
                        self._friction_before[:] = self.contacts.friction  # what grad holds
                        changed = self._update_contacts(x, x0, grad, h, tolerance, residual, final_round)
                    if changed:
                        changes += 1
                        energy = self._refresh(x, x0, xhat, h, grad, energy)
                        residual = self.contacts.residual_speed(grad, h)
                else:
                    changed = False
                # the residual alone: a short update (a line search cut back) is no proof
                # of convergence, and stopping on it left residuals 1700x the tolerance
                converged = not changed and residual < tolerance
                if not accepted or self.linearized:
                    break
                # Newton's corrections shrink fast, so the last one is a poor start for the
                # next solve (its residual can exceed the right-hand side): start from zero
                direction[:] = 0.0
            rounds += 1
            if not m.colliders:
                if self._relag_bodies(x, converged):
                    energy = None  # the friction between bodies changed
                    changes += 1
                    continue
                break
            # grad holds this friction: revise and enforce_cone may change it (revise also
            # when it reports no change, by less than a re-solve is worth)
            self._friction_before[:] = self.contacts.friction
            if not final_round:
                stick_within = _LAST_REVISION_STICK_WITHIN if rounds == _MAX_CONTACT_ROUNDS - 1 else 1.0
                if rounds < _MAX_CONTACT_ROUNDS and self.contacts.revise(x, x0, grad, h, stick_within):
                    changes += 1
                    continue
                final_round = True
            elif cone_solves >= _MAX_CONE_SOLVES:
                break
            # done revising: no sticking contact may end outside the Coulomb cone (the
            # round cap can stop a stick/slip flip-flop there), so any that would slides
            # at the cone's edge, and no lagged friction may exceed mu times the normal
            # impulse of the solve; a last solve (rarely two) then meets the full tolerance
            cone = self.contacts.enforce_cone(grad, x, x0, h)
            if not cone and (self.linearized or residual < self._tolerance):
                if not self._relag_bodies(x, True):
                    break
                energy = None  # the friction between bodies changed
            cone_solves += 1
            changes += int(cone)

        if self._bodies is not None and not (m.colliders or self._pins or self.grab is not None):
            # E is exactly quadratic along a rigid translation (every other term depends on
            # relative positions): its exact minimiser there removes the solve's residual
            # momentum, which CG leaves at the tolerance, so the bodies conserve momentum
            x = x - (m.mass @ (x - xhat)) / m.mass.sum()
        self._correction = x - xhat
        v = (x - x0) / h
        contacts = self.contacts.apply_restitution(v0, v)
        if self._bodies is not None:
            contacts += self._bodies.apply_restitution(x, v0, v)

        self.counters["newton_iterations"] += newton
        self.counters["cg_iterations"] += cg
        self.counters["line_search_backtracks"] += backtracks
        self.counters["line_search_expansions"] += expansions
        self.counters["contact_rounds"] += rounds
        self.counters["contact_changes"] += changes
        self.counters["coarse_level_steps"] += int(self._coarse_step)
        self.last_step = {"newton_iterations": newton, "cg_iterations": cg,
                          "converged": bool(converged and residual < self._tolerance),
                          "residual": residual, "contacts": contacts, "rounds": rounds,
                          "contact_changes": changes}
        self._last_output = State(x, v, state.t + dt)
        return self._last_output

    def _step_limit(self, x, direction, clamped):
        """The longest step along direction the line search may take: CCD's bound where
        bodies may touch (so no iterate crosses a triangle), else _MAX_EXPANSION (the
        colliders stop each particle on its own: ``_trial``)."""
        length = _MAX_EXPANSION if clamped else 1.0
        limit = _MAX_EXPANSION
        if self._bodies is not None:
            limit = length = self._bodies.sweep(x, direction, length)
        return limit

    def _relag_bodies(self, x, converged) -> bool:
        """After a converged solve: lag the friction between bodies from it; True where it
        changed enough to solve again."""
        return (self._bodies is not None and converged and not self.linearized
                and self._bodies.relag(x))

    def _refresh(self, x, x0, xhat, h, grad, energy):
        """E(x) and its gradient after the contact set changed (friction terms from
        ``_friction_before``): x goes onto the new set's constraints; where that moves no
        particle, only the friction term changed, and E and grad shift by its change
        instead of a pass over the springs (about two CG iterations' work; landing n = 30:
        2.13 -> 1.60 evaluations per Newton iteration, 6 % of its time)."""
        before = self._before
        before[:] = x
        self.contacts.project(x)
        if not np.array_equal(x, before):
            return self._objective(x, x0, xhat, h, grad)
        delta = np.subtract(self.contacts.friction, self._friction_before, out=self._friction_delta)
        grad += delta
        return energy + dot(delta, x)

    def _feasible(self, x, x0):
        """The trial point x (in place) with no free particle inside a collider."""
        if self.model.colliders:
            self.contacts.clip(x, x0)
        return x

    def _update_contacts(self, x, x0, grad, h, tolerance, residual, final_round) -> bool:
        """After an accepted Newton iteration: particles E presses into a surface become
        contacts; once the iterate is within the rounds' tolerance factor of the tolerance,
        its multipliers are close, and contacts that pull are freed; in the final round, an
        unconverged iterate that changes no contact brings friction inside the cone (at
        most _MAX_EARLY_CONES times a step), before the solve has polished an iterate the
        change would spoil.  True if anything changed (the solve goes on).

        Waiting for the tolerance itself cost each release and cone change a solve's last
        iterations: Newton per step (with the re-press rule of ``ActiveSet._add``), landing
        n = 20 4.47 -> 4.20 and n = 30 7.83 -> 7.27, same jelly n = 20 3.82 -> 3.48.  The
        cone's fixed point converges about as fast from any iterate (where a stick/slip
        boundary moves, each change moves it about a particle), so it no longer waits for
        the release's closeness either: Newton per step n = 30 same jelly 4.68 -> 4.22,
        landing 7.15 -> 6.85; the default presets within 1 %."""
        close = residual < _ROUND_TOLERANCE_FACTOR * tolerance
        pressed = self.contacts.press(x, x0, grad, h, tolerance)
        released = close and self.contacts.release(grad, h, tolerance)
        if (final_round and residual >= tolerance and not (pressed or released)
                and self._early_cones < _MAX_EARLY_CONES):
            self._early_cones += 1
            return self.contacts.enforce_cone(grad, x, x0, h)
        return pressed or released

    def stiffness_ratio(self, dt: float) -> float:
        """h^2 k / m of a step of dt: its largest over the particles, with k summed over
        each particle's springs (N/m) and m its mass (kg).  Block Jacobi's CG iterations
        grow about as its square root."""
        return dt * dt * self._stiffness_per_mass

    def uses_coarse_level(self, dt: float) -> bool:
        """Whether a step of dt uses a coarse level (two-level, or multilevel where chosen)."""
        if self.coarse_level != "auto":
            return self.coarse_level != "off"
        return (self.model.num_particles >= COARSE_MIN_PARTICLES
                and self.stiffness_ratio(dt) > COARSE_STIFFNESS_RATIO)

    def _coarse_arrays(self, x, h):
        """The coarse level's arrays for filtered_pcg, its matrix rebuilt at the step's
        first solve; empty arrays where the step uses block Jacobi alone; the ``Multilevel``
        itself where chosen (rebuilt also when the contact filter changed).  (It assembles
        the clamped blocks into the solver's own buffers, which the solve then overwrites.)"""
        if not self.uses_coarse_level(h):
            return NO_COARSE_LEVEL
        if self._coarse is None:
            multilevel = self.coarse_level == "multilevel"
            self._coarse = Multilevel(self.model) if multilevel else CoarseLevel(self.model)
        c = self._coarse
        # the multilevel's first level has small aggregates, which a contact change that the
        # levels do not know of leaves a poor match (more Newton iterations): rebuild then
        if not self._coarse_step or (isinstance(c, Multilevel)
                                     and not np.array_equal(c.modes, self._filter_mode())):
            self._assemble(x, h, True)
            c.update(self.model, self._blocks, self._filter_mode(), self.contacts.normal)
            self._coarse_step = True
        if isinstance(c, Multilevel):
            return c
        return c.aggregate, c.factor, c.rhs, c.solution

    def _newton_direction(self, x, h, grad, guess, tolerance, precise=True):
        """Solve H d = -grad by filtered PCG: exact Hessian, clamped where it is indefinite.

        Where CG on the exact Hessian meets negative curvature after its first
        iteration, its iterate so far is the direction (truncated Newton); only where it
        meets it at once is the clamped Hessian solved.

        Returns the direction, the CG iterations of every attempt, and whether the
        clamped Hessian gave it.

        Inexact Newton: CG stops at the relative ``cg_tolerance``, which Newton's own
        quadratic convergence makes up for far from the solution, or as soon as no
        particle's linear residual exceeds half the Newton tolerance, so that the last
        solve lands inside the tolerance rather than one short.  (Tightening the relative
        tolerance with the residual instead over-solved the early iterations: 24 CG
        iterations per step on the spinning cube where 12 do.)  Unless ``precise``, it
        stops at _ROUND_CG_TOLERANCE_FACTOR times the relative tolerance: an active-set
        round's solve only has to find the contact set, and a final solve far from
        converged (_LOOSE_SOLVE_RESIDUAL) has its cone changes still to come.
        """
        rtol = self.cg_tolerance
        if not (precise or self.linearized):
            rtol *= _ROUND_CG_TOLERANCE_FACTOR
        # in momentum per mass (m/s times h); a linearised step has no later iteration to
        # correct it, so it solves to the CG tolerance alone
        atol = 0.0 if self.linearized else 0.5 * tolerance * h
        total = 0
        coarse = self._coarse_arrays(x, h)
        rhs = np.negative(grad, out=self._rhs)
        constrained, mass = self._filter_mode(), self._mass_diagonal(h)
        for clamp in (False, True):
            self._assemble(x, h, clamp)
            direction = guess.copy()
            if isinstance(coarse, Multilevel):
                iterations = coarse.solve(self._pcg, self._blocks, self._diagonal, rhs, direction, constrained,
                                          self.contacts.normal, rtol, atol, _MAX_CG_ITERATIONS, mass, self._pairs)
            else:
                iterations = self._pcg.solve(self._blocks, self._diagonal, rhs, direction, constrained,
                                             self.contacts.normal, rtol, atol, _MAX_CG_ITERATIONS, coarse,
                                             mass, self._pairs)
            total += abs(iterations)
            # negative curvature met after some progress: CG's iterate up to there
            # (Steihaug's truncated Newton step) lowers the quadratic model and is a descent
            # direction, usually a better one than the clamped Hessian's (measured, Newton
            # per step on the landing at n = 30: 6.68; the clamped Hessian wherever CG meets
            # negative curvature 8.75, the clamped Hessian always 18.25 with 8 steps short of
            # the tolerance).  Its buckling steps are long, up to 160 m/s at n = 30, and are
            # still worth it: cut to one rest length (a trust region) they cost 6.80, to half
            # of one 7.78
            truncated = iterations < -1
            if (iterations >= 0 or truncated) and dot(grad, direction) < 0.0:
                return direction, total, clamp
            if not clamp:
                self.counters["clamped_solves"] += 1
        return direction, total, True
