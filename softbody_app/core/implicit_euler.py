"""Backward (implicit) Euler by Newton's method on the incremental potential.

One step solves  min_x E(x)  subject to contact (see ``implicit_terms`` for E):
Newton directions come from the Baraff & Witkin system, kept as one 3x3 block per
spring in buffers allocated once per model and solved by filtered PCG (``pcg``); the
same matrix as a SciPy sparse matrix is ``ImplicitEuler.hessian``, and a test checks
the solver's directions against SciPy's sparse direct solve.  A backtracking line
search makes every Newton iteration decrease E; where the exact Hessian is indefinite
(compressed springs) CG's iterate up to the negative curvature is the direction, or,
if CG meets it at once, the clamped Hessian's step, which falls short where springs
buckle and is doubled while E keeps falling.  Newton starts from the inertial
prediction and stops as soon as no particle's unbalanced momentum per mass exceeds
the tolerance, so a relaxed body in free flight costs one gradient evaluation.

Where contact is resolved, and why: inside the solve.  Projecting particles out
after a large step compresses the springs above them with nothing to balance them
and pumps energy into the body; correcting friction after the solve does the same
sideways.  So each contacting particle is a constraint of the solve, in one of two
modes, with the rules the explicit methods apply after their step:

* sliding: its normal position lies on the surface (a filtered degree of freedom)
  and kinetic friction, mu times the normal impulse against the sliding direction,
  enters E as a linear term (lagged over active-set rounds);
* sticking: it stays where it was tangentially (all three degrees filtered).

The active set starts from the free-flight prediction x0 + h v0 + h^2 g and is
revised after each solve (each converged to ten times the tolerance: these rounds
only have to find the contact set): particles that still end inside are added,
those whose contact force pulls (Lagrange multiplier n . dE/dx_i < 0) are released,
sticking ones whose friction force would leave the Coulomb cone start sliding, and
sliding ones that reverse stick.  After the last revision any sticking contact still
outside the cone slides at its edge and any lagged friction above mu times the
normal impulse is lowered to it; a final solve (at most two) meets the tolerance, so
no tangential impulse exceeds mu times the normal one.  The multiplier is h times
the contact impulse.
After the solve, restitution sets the normal velocity of fast impacts to
``-e v_approach``, with the particle's own free-flight approach velocity; it changes no
position, so it cannot load a spring.
"""
from __future__ import annotations

import numpy as np

from .contact import restitution_velocity
from .implicit_terms import potential, potential_and_gradient, spring_directions, spring_hessian_blocks
from .model import State
from .pcg import filtered_pcg
from .sparsity import hessian_matrix

FREE, SLIDE, STICK = 0, 1, 2
_ARMIJO = 1e-4             # sufficient-decrease constant of the line search
_MAX_BACKTRACKS = 30
_MAX_EXPANSION = 16.0       # longest step, in clamped Newton steps, the line search tries
_MAX_CONTACT_ROUNDS = 3    # active-set revisions per step
_ROUND_TOLERANCE_FACTOR = 10.0  # Newton tolerance of the active-set rounds, times the final one
_MAX_CG_ITERATIONS = 1000
_MAX_CONE_SOLVES = 2      # solves after the last revision that bring friction into the cone
_STICK_SPEED = 1e-3        # m/s: a new contact slower than this tangentially starts sticking
_FRICTION_SHIFT_SPEED = 1e-3  # m/s: re-solve when a lagged friction change would move a
                              # particle faster than this


class ImplicitEuler:
    """Backward Euler, order 1, unconditionally stable for the linearised springs.

    newton_tolerance: m/s; Newton stops when the largest position update divided by
    dt falls below it.  max_newton_iterations caps the iterations per step.
    cg_tolerance: relative (preconditioned) residual of each linear solve.
    linearized: a single Newton iteration per active-set round; without contact this
    is exactly Baraff & Witkin's linearised step.
    """

    name = "implicit-euler"
    order = 1

    def __init__(self, model, newton_tolerance: float = 1e-4, max_newton_iterations: int = 50,
                 cg_tolerance: float = 1e-3, linearized: bool = False):
        self.model = model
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
        self._mode = np.zeros(n, dtype=np.int8)
        self._normal = np.zeros((n, 3))
        self._anchor = np.zeros((n, 3))
        self._friction = np.zeros((n, 3))  # h mu J_n t: gradient of the kinetic friction term
        self._collider = np.full(n, -1, dtype=np.int64)
        self._last_dt = None
        self._last_output = None
        self._correction = None
        self._inv_mass = 1.0 / model.mass
        self._inv_mass_max = float(self._inv_mass.max())
        self.counters = {"newton_iterations": 0, "cg_iterations": 0, "unconverged_steps": 0,
                         "clamped_solves": 0, "line_search_backtracks": 0,
                         "line_search_expansions": 0, "contact_rounds": 0}
        self.last_step = {}

    # --- E and its derivatives -------------------------------------------------------
    def _args(self):
        m = self.model
        return m.mass, m.spring_ends, m.rest_length, m.spring_stiffness, m.spring_damping

    def _objective(self, x, x0, xhat, h, grad):
        mass, ends, rest, k, d = self._args()
        energy = potential_and_gradient(x, x0, xhat, mass, ends, rest, k, d, self._u0, h, grad)
        grad += self._friction
        return energy + float(np.vdot(self._friction, x))

    def _objective_value(self, x, x0, xhat, h):
        mass, ends, rest, k, d = self._args()
        return (potential(x, x0, xhat, mass, ends, rest, k, d, self._u0, h)
                + float(np.vdot(self._friction, x)))

    def _assemble(self, x, h, clamp):
        mass, ends, rest, k, d = self._args()
        spring_hessian_blocks(x, mass, ends, rest, k, d, self._u0, h, clamp, self._blocks, self._diagonal)

    def hessian(self, x, h, clamp=True):
        """The Hessian of E at x as a (3N, 3N) SciPy BSR matrix (the solver itself keeps it
        as per-spring blocks and never forms this)."""
        self._assemble(x, h, clamp)
        return hessian_matrix(self.model.spring_ends, self._blocks, self.model.mass)

    # --- contact active set ----------------------------------------------------------
    def _distances(self, x, x0):
        """Per particle the smallest signed distance over colliders, and which collider."""
        phi = np.full(len(x), np.inf)
        which = np.full(len(x), -1, dtype=np.int64)
        for c, collider in enumerate(self.model.colliders):
            d = collider.signed_distance(x, x0)
            closer = d < phi
            phi[closer] = d[closer]
            which[closer] = c
        return phi, which

    def _add_contacts(self, idx, which, x0, velocity, h):
        """Make particles ``idx`` contacts: sticking if barely moving sideways, else sliding."""
        m = self.model
        for c, collider in enumerate(m.colliders):
            sel = idx[which == c]
            if not sel.size:
                continue
            normal = collider.normals(x0[sel])
            vn = np.einsum("ij,ij->i", velocity[sel], normal)
            tangential = velocity[sel] - vn[:, None] * normal
            speed = np.linalg.norm(tangential, axis=1)
            self._collider[sel] = c
            self._normal[sel] = normal
            self._anchor[sel] = collider.closest_point(x0[sel])
            sticking = (speed < _STICK_SPEED) & (m.contact.friction > 0.0)  # without friction nothing sticks
            self._mode[sel] = np.where(sticking, STICK, SLIDE)
            # first guess of the normal impulse per step: stop the approach and carry the weight
            gn = -h * (normal @ m.gravity)
            impulse = m.mass[sel] * np.maximum(0.0, -vn + gn)
            direction = tangential / np.maximum(speed, 1e-300)[:, None]
            self._friction[sel] = np.where(sticking[:, None], 0.0,
                                           (h * m.contact.friction * impulse)[:, None] * direction)

    def _contact_impulses(self, idx, grad):
        """Normal part, tangential vector and its norm of the contact impulse (times h) at idx.

        At a converged solve dE/dx_i = h J_i plus the friction term's own gradient.
        """
        normal = self._normal[idx]
        impulse = grad[idx] - self._friction[idx]
        jn = np.einsum("ij,ij->i", impulse, normal)
        jt = impulse - jn[:, None] * normal
        return jn, jt, np.linalg.norm(jt, axis=1)

    def _enforce_cone(self, grad) -> bool:
        """Bring every contact's friction inside the Coulomb cone of its current normal impulse.

        Sticking contacts whose friction exceeds mu J_n slide at the cone's edge instead,
        and sliding ones whose lagged friction exceeds mu J_n get it lowered to mu J_n.
        True when anything changed (the caller then solves once more).
        """
        idx = np.flatnonzero(self._mode != FREE)
        if not idx.size:
            return False
        mu = self.model.contact.friction
        jn, jt, jt_norm = self._contact_impulses(idx, grad)
        jn = np.maximum(jn, 0.0)
        changed = False
        sticking = self._mode[idx] == STICK
        over = sticking & (jt_norm > mu * jn * (1 + 1e-9) + 1e-12)
        if over.any():
            s = idx[over]
            self._mode[s] = SLIDE
            self._friction[s] = (mu * jn[over])[:, None] * (-jt[over] / jt_norm[over, None])
            changed = True
        sliding = ~sticking
        if sliding.any():
            s = idx[sliding]
            lagged = np.linalg.norm(self._friction[s], axis=1)
            cap = mu * jn[sliding]
            high = lagged > cap * (1 + 1e-3) + 1e-12
            if high.any():
                scale = cap[high] / np.maximum(lagged[high], 1e-300)
                self._friction[s[high]] *= scale[:, None]
                changed = True
        return changed

    def _seed_contacts(self, x0, v0, xhat, h):
        """Start from last step's contacts (same mode and friction) plus the predicted new ones."""
        m = self.model
        previous = self._mode != FREE
        if previous.any() and self._last_dt is not None:
            keep = np.flatnonzero(previous)
            phi = np.full(len(keep), np.inf)
            for c, collider in enumerate(m.colliders):
                sel = self._collider[keep] == c
                if sel.any():
                    phi[sel] = collider.signed_distance(x0[keep[sel]])
            # particles still touching their collider carry over, also those moving away:
            # in a heavy body most bounced by restitution are pressed down again, and the
            # first revision releases any whose contact pulls (n = 20 landing: 10.1 -> 8.3
            # Newton iterations per step)
            gone = keep[phi > m.contact.tolerance]
            self._mode[gone] = FREE
            self._friction[gone] = 0.0
            stick = np.flatnonzero(self._mode == STICK)
            for c, collider in enumerate(m.colliders):
                sel = stick[self._collider[stick] == c]
                if sel.size:
                    self._anchor[sel] = collider.closest_point(x0[sel])
            self._friction *= (h / self._last_dt) ** 2  # h mu J_n with a resting J_n ~ h
        else:
            self._mode[:] = FREE
            self._friction[:] = 0.0
        self._last_dt = h
        phi, which = self._distances(xhat, x0)
        hit = np.flatnonzero((phi < 0.0) & (self._mode == FREE))
        if hit.size:
            self._add_contacts(hit, which[hit], x0, v0, h)

    def reset_contacts(self):
        """Forget the carried-over contact set (call when the state is replaced)."""
        self._mode[:] = FREE
        self._friction[:] = 0.0
        self._last_dt = None

    def _project(self, x):
        """Sliding contacts onto their surface, sticking ones onto their anchor."""
        sticking = self._mode == STICK
        x[sticking] = self._anchor[sticking]
        idx = np.flatnonzero(self._mode == SLIDE)
        for c, collider in enumerate(self.model.colliders):
            sel = idx[self._collider[idx] == c]
            if sel.size:
                x[sel] = collider.closest_point(x[sel])
                self._normal[sel] = collider.normals(x[sel])

    def _revise_contacts(self, x, x0, grad, h) -> bool:
        """One active-set revision after a converged solve; True when anything changed."""
        m = self.model
        mu = m.contact.friction
        changed = False
        active = self._mode != FREE
        idx = np.flatnonzero(active)
        if idx.size:
            normal = self._normal[idx]
            jn, jt, jt_norm = self._contact_impulses(idx, grad)
            release = jn < 0.0
            mode = self._mode[idx]
            # a sticking contact whose friction would leave the Coulomb cone starts to slide
            slip = (mode == STICK) & ~release & (jt_norm > mu * jn * (1 + 1e-9) + 1e-12)
            velocity = (x[idx] - x0[idx]) / h
            vt = velocity - np.einsum("ij,ij->i", velocity, normal)[:, None] * normal
            slow = np.linalg.norm(vt, axis=1) < _STICK_SPEED
            reverse = (mode == SLIDE) & ~release & (mu > 0.0) & (
                slow | (np.einsum("ij,ij->i", vt, self._friction[idx]) <= 0.0))
            if release.any():
                rel = idx[release]
                self._mode[rel] = FREE
                self._friction[rel] = 0.0
                changed = True
            if slip.any():
                s = idx[slip]
                self._mode[s] = SLIDE
                # it slides the way the constraint was holding it back from
                self._friction[s] = mu * jn[slip, None] * (-jt[slip] / jt_norm[slip, None])
                changed = True
            if reverse.any():
                r = idx[reverse]
                self._mode[r] = STICK
                self._anchor[r] = x[r] - h * vt[reverse]
                self._friction[r] = 0.0
                changed = True
            sliding = (mode == SLIDE) & ~release & ~reverse
            if sliding.any():
                s = idx[sliding]
                speed = np.linalg.norm(vt[sliding], axis=1)
                moving = speed > 0.0
                new = mu * jn[sliding, None] * vt[sliding] / np.maximum(speed, 1e-300)[:, None]
                new[~moving] = self._friction[s][~moving]
                old = self._friction[s]
                # a change dL of the friction term shifts the particle by about dL / m
                shift_speed = np.linalg.norm(new - old, axis=1) / (m.mass[s] * h)
                moved = shift_speed > _FRICTION_SHIFT_SPEED
                self._friction[s] = new
                changed |= bool(moved.any())
        phi, which = self._distances(x, x0)
        new = (self._mode == FREE) & (phi < 0.0)
        if new.any():
            ids = np.flatnonzero(new)
            self._add_contacts(ids, which[ids], x0, (x - x0) / h, h)
            changed = True
        return changed

    # --- the step ----------------------------------------------------------------------
    def step(self, state: State, dt: float) -> State:
        m = self.model
        h = dt
        x0, v0 = state.x, state.v
        if state is not self._last_output:
            self.reset_contacts()  # the contacts carried over belong to another state
        spring_directions(x0, m.spring_ends, self._u0)
        xhat = x0 + h * v0 + (h * h) * m.gravity
        if m.colliders:
            self._seed_contacts(x0, v0, xhat, h)

        # Newton starts at x0, where its first step is Baraff & Witkin's linearised one;
        # a full solve starts at the inertial prediction xhat, which is nearer the answer
        # (exactly it for a relaxed body in free flight, which then costs no iteration)
        x = x0.copy() if self.linearized else xhat.copy()
        grad = self._grad
        direction = self._direction
        if self.linearized:
            direction[:] = h * v0
        elif self._correction is not None and state is self._last_output:
            direction[:] = self._correction  # last step's correction to the prediction
        else:
            direction[:] = 0.0
        newton = cg = backtracks = rounds = cone_solves = expansions = 0
        # active-set rounds only have to find which contacts hold, so they stop at a
        # looser tolerance; the last solve, with the contact set fixed, meets the user's
        final_round = not m.colliders
        while True:
            if self._mode.any():
                self._project(x)
            energy = self._objective(x, x0, xhat, h, grad)
            tolerance = self.newton_tolerance * (1.0 if final_round else _ROUND_TOLERANCE_FACTOR)
            residual = self._residual_speed(grad, h)
            converged = residual < tolerance and not self.linearized
            while not converged and newton < self.max_newton_iterations:
                direction, iterations, clamped = self._newton_direction(x, h, grad, direction, tolerance)
                cg += iterations
                newton += 1
                slope = float(np.vdot(grad, direction))
                alpha = 1.0
                accepted = False
                if slope < 0.0:
                    # the full step is almost always taken: evaluate it with its gradient,
                    # so that the accepted point needs no second pass
                    trial = x + direction
                    trial_energy = self._objective(trial, x0, xhat, h, self._trial_grad)
                    for _ in range(_MAX_BACKTRACKS):
                        if trial_energy <= energy + _ARMIJO * alpha * slope:
                            accepted = True
                            break
                        alpha *= 0.5
                        backtracks += 1
                        trial = x + alpha * direction
                        trial_energy = self._objective_value(trial, x0, xhat, h)
                    if accepted and alpha == 1.0 and clamped:
                        # the clamped Hessian overstates the curvature where springs buckle,
                        # so its step falls short there: go on while E keeps falling
                        while alpha < _MAX_EXPANSION:
                            longer = x + (2.0 * alpha) * direction
                            longer_energy = self._objective_value(longer, x0, xhat, h)
                            if longer_energy >= trial_energy:
                                break
                            alpha *= 2.0
                            trial, trial_energy = longer, longer_energy
                            expansions += 1
                step_size = alpha * float(np.max(np.abs(direction), initial=0.0)) / h
                if accepted:
                    x = trial
                    if alpha == 1.0 and not self._curved_sliding():
                        energy = trial_energy
                        # swap the buffers (the step keeps using the local name ``grad``)
                        self._grad, self._trial_grad = self._trial_grad, self._grad
                        grad = self._grad
                    else:
                        if self._curved_sliding():
                            self._project(x)  # back onto the curved surface the step left tangentially
                        energy = self._objective(x, x0, xhat, h, grad)
                    residual = self._residual_speed(grad, h)
                converged = step_size < tolerance or residual < tolerance
                if not accepted or self.linearized:
                    break
                # Newton's corrections shrink fast, so the last one is a poor start for the
                # next solve (its residual can exceed the right-hand side): start from zero
                direction[:] = 0.0
            rounds += 1
            if not m.colliders:
                break
            if not final_round:
                if rounds < _MAX_CONTACT_ROUNDS and self._revise_contacts(x, x0, grad, h):
                    continue
                final_round = True
            elif cone_solves >= _MAX_CONE_SOLVES:
                break
            # done revising: no sticking contact may end outside the Coulomb cone (the
            # round cap can stop a stick/slip flip-flop there), so any that would slides
            # at the cone's edge, and no lagged friction may exceed mu times the normal
            # impulse of the solve; a last solve (rarely two) then meets the full tolerance
            if not self._enforce_cone(grad) and (self.linearized or residual < self.newton_tolerance):
                break
            cone_solves += 1

        if m.colliders:
            # an active-set round cap can leave a late contact slightly inside: lift it out
            phi, which = self._distances(x, x0)
            for c, collider in enumerate(m.colliders):
                inside = np.flatnonzero((phi < 0.0) & (which == c) & (self._mode == FREE))
                if inside.size:
                    x[inside] = collider.closest_point(x[inside])
        self._correction = x - xhat
        v = (x - x0) / h
        contacts = np.flatnonzero(self._mode != FREE)
        if contacts.size:
            # the approach speed is the particle's own free-flight one; the impulse of the
            # solve also carries the momentum of the body behind it, which must not bounce
            normal = self._normal[contacts]
            approach = np.minimum(np.einsum("ij,ij->i", xhat[contacts] - x0[contacts], normal) / h, 0.0)
            vn = np.einsum("ij,ij->i", v[contacts], normal)
            vn_new = restitution_velocity(vn, approach, m.contact)
            v[contacts] += (vn_new - vn)[:, None] * normal

        self.counters["newton_iterations"] += newton
        self.counters["cg_iterations"] += cg
        self.counters["line_search_backtracks"] += backtracks
        self.counters["line_search_expansions"] += expansions
        self.counters["contact_rounds"] += rounds
        self.counters["unconverged_steps"] += int(not converged and not self.linearized)
        self.last_step = {"newton_iterations": newton, "cg_iterations": cg, "converged": converged,
                          "contacts": int(contacts.size), "rounds": rounds}
        self._last_output = State(x, v, state.t + dt)
        return self._last_output

    def _newton_direction(self, x, h, grad, guess, tolerance):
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
        iterations per step on the spinning cube where 12 do.)
        """
        rtol = self.cg_tolerance
        # in momentum per mass (m/s times h); a linearised step has no later iteration to
        # correct it, so it solves to the CG tolerance alone
        atol = 0.0 if self.linearized else 0.5 * tolerance * h
        m = self.model
        total = 0
        for clamp in (False, True):
            self._assemble(x, h, clamp)
            direction = guess.copy()
            iterations = filtered_pcg(m.spring_ends, self._blocks, m.mass, self._diagonal, -grad,
                                      direction, self._mode, self._normal, rtol, atol,
                                      _MAX_CG_ITERATIONS)
            total += abs(iterations)
            # negative curvature met after some progress: CG's iterate up to there
            # (Steihaug's truncated Newton step) lowers the quadratic model and is a descent
            # direction, usually a better one than the clamped Hessian's
            truncated = iterations < -1
            if (iterations >= 0 or truncated) and float(np.vdot(grad, direction)) < 0.0:
                return direction, total, clamp
            if not clamp:
                self.counters["clamped_solves"] += 1
        return direction, total, True

    def _residual_speed(self, grad, h) -> float:
        """Largest unbalanced momentum per mass (m/s) over the unconstrained directions."""
        if not self._mode.any():
            return float(np.max(np.abs(grad), initial=0.0)) * self._inv_mass_max / h
        r = grad * self._inv_mass[:, None]
        sliding = self._mode == SLIDE
        r[sliding] -= np.einsum("ij,ij->i", r[sliding], self._normal[sliding])[:, None] * self._normal[sliding]
        r[self._mode == STICK] = 0.0
        return float(np.max(np.abs(r), initial=0.0)) / h

    def _curved_sliding(self) -> bool:
        return bool((self._mode == SLIDE).any()) and any(
            c.kind != "plane" for c in self.model.colliders)
