"""The implicit solver's contact active set: which particles touch a collider, and how.

Each contacting particle is a constraint of the Newton solve: sliding (its normal
position on the surface, kinetic friction h mu J_n t a lagged linear term of E) or, where
mu > 0, sticking (all three directions filtered).  ``seed`` starts a step from the last
step's contacts and the free-flight prediction; ``clip`` and ``press`` keep Newton's
iterates out of the colliders; ``release`` frees contacts that pull; ``revise`` updates
the set from the Lagrange multipliers (n . dE/dx_i, h times the contact impulse) after
each round; ``enforce_cone`` brings friction inside the Coulomb cone for the final solve.
``ImplicitEuler.step`` runs the rounds; this class holds no Newton state.  The rules and
why they are so: docs/implicit-solver.md, section 4.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .contact_law import coulomb_fractions, rebound_speeds

FREE, SLIDE, STICK = 0, 1, 2
_STICK_SPEED = 1e-3        # m/s: a new contact slower than this tangentially starts sticking
_FRICTION_SHIFT_SPEED = 1e-3  # m/s: re-solve when a lagged friction change would move a
                              # particle faster than this
_SURFACE = 1e-9            # m: a free particle this close to a collider lies on its surface
_MAX_RELEASES = 3          # release events per step (each costs a re-solve)


@njit(cache=True, nogil=True)
def unbalanced_per_mass(grad, inv_mass, mode, normal):
    """max over particles and components of grad_i / m_i with each contact's constrained
    part removed (the normal part of a sliding one, all of a sticking one): in kg m/s
    per kg times h.  (The numpy version, with its temporaries, took 41 us a call on the
    default cube, called about six times a step: 6 % of the implicit step.)"""
    largest = 0.0
    for i in range(grad.shape[0]):
        if mode[i] == STICK:
            continue
        r0 = grad[i, 0] * inv_mass[i]
        r1 = grad[i, 1] * inv_mass[i]
        r2 = grad[i, 2] * inv_mass[i]
        if mode[i] == SLIDE:
            along = r0 * normal[i, 0] + r1 * normal[i, 1] + r2 * normal[i, 2]
            r0 -= along * normal[i, 0]
            r1 -= along * normal[i, 1]
            r2 -= along * normal[i, 2]
        largest = max(largest, abs(r0), abs(r1), abs(r2))
    return largest


class ActiveSet:
    """Per particle: contact mode (FREE, SLIDE, STICK), collider, normal, stick anchor and
    lagged friction term, in arrays allocated once per model."""

    def __init__(self, model):
        n = model.num_particles
        self.model = model
        self.mode = np.zeros(n, dtype=np.int8)
        self.normal = np.zeros((n, 3))
        self.anchor = np.zeros((n, 3))
        self.friction = np.zeros((n, 3))  # h mu J_n t: gradient of the kinetic friction term
        self.collider = np.full(n, -1, dtype=np.int64)
        self.fixed = np.zeros(n, dtype=bool)  # pinned particles (``pins``): never contacts
        self.last_dt = None
        self.releases = 0  # release events this step
        self.released = np.zeros(n, dtype=bool)  # freed by ``release`` this step
        self._inv_mass = 1.0 / model.mass
        self._clipped = None  # (x, distances, colliders) of clip's last point
        self._predicted = np.zeros((n, 3))  # seed's predicted end of the step
        self._speed2 = np.zeros(n)

    def any(self) -> bool:
        return bool(self.mode.any())

    def distances(self, x, x0):
        """Per particle the smallest signed distance over colliders, and which collider."""
        phi = np.full(len(x), np.inf)
        which = np.full(len(x), -1, dtype=np.int64)
        for c, collider in enumerate(self.model.colliders):
            d = collider.signed_distance(x, x0)
            closer = d < phi
            phi[closer] = d[closer]
            which[closer] = c
        return phi, which

    def _add(self, idx, which, x0, velocity, h):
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
            self.collider[sel] = c
            self.normal[sel] = normal
            self.anchor[sel] = collider.closest_point(x0[sel])
            sticking = (speed < _STICK_SPEED) & (m.contact.friction > 0.0)  # without friction nothing sticks
            self.mode[sel] = np.where(sticking, STICK, SLIDE)
            # first guess of the normal impulse per step: stop the approach and carry the weight
            gn = -h * (normal @ m.gravity)
            impulse = m.mass[sel] * np.maximum(0.0, -vn + gn)
            direction = tangential / np.maximum(speed, 1e-300)[:, None]
            # a particle released this step was pulling a moment ago: its normal impulse is
            # near zero, not the first guess's, and a guessed friction dragging it made it
            # pull again (released and pressed back in turn until the release cap)
            impulse[self.released[sel]] = 0.0
            self.friction[sel] = np.where(sticking[:, None], 0.0,
                                           (h * m.contact.friction * impulse)[:, None] * direction)

    def _impulses(self, idx, grad):
        """Normal part, tangential vector and its norm of the contact impulse (times h) at idx.

        At a converged solve dE/dx_i = h J_i plus the friction term's own gradient.
        """
        normal = self.normal[idx]
        impulse = grad[idx] - self.friction[idx]
        jn = np.einsum("ij,ij->i", impulse, normal)
        jt = impulse - jn[:, None] * normal
        return jn, jt, np.linalg.norm(jt, axis=1)

    def _stopping(self, idx, vt, h):
        """The friction term that would stop each contact's sliding, were it alone: the lagged
        term plus its tangential momentum over the step (times h), and its norm.

        Kinetic friction points along it, not along the sliding velocity: where friction is
        strong the velocity mostly answers the lagged term's own error, and following the
        velocity swung the term by up to 90 degrees a round and left it pushing particles
        along their sliding (a proximal update, where that was a fixed-point one)."""
        stopping = self.friction[idx] + (self.model.mass[idx] * h)[:, None] * vt
        return stopping, np.linalg.norm(stopping, axis=1)

    def _sliding_velocity(self, idx, x, x0, h):
        """Tangential velocity (m/s) of contacts idx over the step from x0 to x."""
        normal = self.normal[idx]
        velocity = (x[idx] - x0[idx]) / h
        return velocity - np.einsum("ij,ij->i", velocity, normal)[:, None] * normal

    def _stick(self, ids, x, vt, h):
        """Contacts ids stick where they were at the step's start (x - h vt tangentially,
        put back onto a curved surface, which the tangent leaves)."""
        self.mode[ids] = STICK
        start = x[ids] - h * vt
        for c, collider in enumerate(self.model.colliders):
            sel = self.collider[ids] == c
            if sel.any():
                start[sel] = collider.closest_point(start[sel])
        self.anchor[ids] = start
        self.friction[ids] = 0.0

    def _free(self, ids):
        """Particles ids are no longer contacts (and carry no friction term)."""
        self.mode[ids] = FREE
        self.friction[ids] = 0.0

    @staticmethod
    def _turned(stopping, stopping_norm, cap):
        """Kinetic friction at the cone's edge cap, along the friction that would stop it."""
        return (cap / np.maximum(stopping_norm, 1e-300))[:, None] * stopping

    def enforce_cone(self, grad, x, x0, h) -> bool:
        """Bring every contact's friction inside the Coulomb cone of its current normal impulse.

        Sticking contacts whose friction exceeds mu J_n slide at the cone's edge instead,
        sliding ones whose lagged friction differs from mu J_n by more than 0.1 % get mu
        J_n (Coulomb's kinetic friction is on the cone's edge, not inside it), and
        sliding ones whose friction pushes them along their sliding (x - x0 over h) stick or
        turn.  True when anything changed (the caller then solves once more).
        """
        idx = np.flatnonzero(self.mode != FREE)
        if not idx.size:
            return False
        mu = self.model.contact.friction
        jn, jt, jt_norm = self._impulses(idx, grad)
        jn = np.maximum(jn, 0.0)
        changed = False
        sticking = self.mode[idx] == STICK
        over = sticking & (jt_norm > mu * jn * (1 + 1e-9) + 1e-12)
        if over.any():
            s = idx[over]
            self.mode[s] = SLIDE
            self.friction[s] = (mu * jn[over])[:, None] * (-jt[over] / jt_norm[over, None])
            changed = True
        sliding = ~sticking
        if sliding.any():
            s = idx[sliding]
            lagged = np.linalg.norm(self.friction[s], axis=1)
            cap = mu * jn[sliding]
            # kinetic friction is mu J_n, not at most that: a lagged term below the cone (a
            # new contact's first guess carries only its own weight) is raised to it too
            off = np.abs(lagged - cap) > 1e-3 * cap + 1e-12
            if off.any():
                vt = self._sliding_velocity(s[off], x, x0, h)
                stopping, stopping_norm = self._stopping(s[off], vt, h)
                scale = cap[off] / np.maximum(lagged[off], 1e-300)
                new = np.where((lagged[off] > 0.0)[:, None], scale[:, None] * self.friction[s[off]],
                               self._turned(stopping, stopping_norm, cap[off]))
                self.friction[s[off]] = new
                changed = True
            if mu > 0.0:
                # kinetic friction opposes sliding: where the last solve left a lagged term
                # pushing its particle along its sliding, the contact sticks if friction could
                # stop it, else its friction turns as in ``revise``
                vt = self._sliding_velocity(s, x, x0, h)
                pushing = (np.einsum("ij,ij->i", self.friction[s], vt) < 0.0) & (
                    np.linalg.norm(vt, axis=1) > _STICK_SPEED)
                if pushing.any():
                    p = s[pushing]
                    stopping, stopping_norm = self._stopping(p, vt[pushing], h)
                    hold = stopping_norm <= cap[pushing]
                    self._stick(p[hold], x, vt[pushing][hold], h)
                    turn = ~hold
                    self.friction[p[turn]] = self._turned(stopping[turn], stopping_norm[turn],
                                                          cap[pushing][turn])
                    changed = True
        return changed

    def seed(self, x0, v0, xhat, h, correction=None):
        """Start from last step's contacts (same mode and friction) plus the predicted new ones:
        free particles that the inertial prediction xhat puts inside a collider, where a
        barely moving one (slower than _STICK_SPEED) is predicted at xhat plus ``correction``,
        last step's x - xhat, if given.

        What held a resting particle back last step (its springs, against its fall) holds it
        now; without it, particles at the rim of the bowl's resting contact patch were seeded
        from their fall and freed as pulling at every step, one Newton iteration each (the
        bowl, 20 s at 1/60 s: 3973 -> 3405 Newton and 22536 -> 15948 CG iterations).  A moving
        particle's correction lags its motion: applied to all, it cost the landing at n = 20
        4.23 -> 4.38 Newton iterations per step."""
        m = self.model
        previous = self.mode != FREE
        if previous.any() and self.last_dt is not None:
            keep = np.flatnonzero(previous)
            phi = np.full(len(keep), np.inf)
            for c, collider in enumerate(m.colliders):
                sel = self.collider[keep] == c
                if sel.any():
                    phi[sel] = collider.signed_distance(x0[keep[sel]])
            # particles still touching their collider carry over, also those moving away:
            # in a heavy body most bounced by restitution are pressed down again, and the
            # first revision releases any whose contact pulls (n = 20 landing: 10.1 -> 8.3
            # Newton iterations per step)
            gone = keep[phi > m.contact.tolerance]
            self._free(gone)
            stick = np.flatnonzero(self.mode == STICK)
            for c, collider in enumerate(m.colliders):
                sel = stick[self.collider[stick] == c]
                if sel.size:
                    self.anchor[sel] = collider.closest_point(x0[sel])
            self.friction *= (h / self.last_dt) ** 2  # h mu J_n with a resting J_n ~ h
        else:
            self.mode[:] = FREE
            self.friction[:] = 0.0
        self.last_dt = h
        self.releases = 0
        self.released[:] = False
        predicted = xhat
        if correction is not None:
            predicted = self._predicted
            speed2 = np.einsum("ij,ij->i", v0, v0, out=self._speed2)
            np.multiply(speed2[:, None] < _STICK_SPEED ** 2, correction, out=predicted)
            predicted += xhat
        phi, which = self.distances(predicted, x0)
        self._free(np.flatnonzero(self.fixed & (self.mode != FREE)))  # pinned since last step
        hit = np.flatnonzero((phi < 0.0) & (self.mode == FREE) & ~self.fixed)
        if hit.size:
            self._add(hit, which[hit], x0, v0, h)

    def reset(self):
        """Forget the carried-over contact set (call when the state is replaced)."""
        self.mode[:] = FREE
        self.friction[:] = 0.0
        self.last_dt = None

    def project(self, x):
        """Sliding contacts onto their surface, sticking ones onto their anchor."""
        sticking = self.mode == STICK
        x[sticking] = self.anchor[sticking]
        idx = np.flatnonzero(self.mode == SLIDE)
        for c, collider in enumerate(self.model.colliders):
            sel = idx[self.collider[idx] == c]
            if sel.size:
                x[sel] = collider.closest_point(x[sel])
                self.normal[sel] = collider.normals(x[sel])

    def revise(self, x, x0, grad, h, stick_within=1.0) -> bool:
        """One active-set revision after a converged solve; True when anything changed.

        A sliding contact sticks where it barely moves, or where the friction that would stop
        it lies within ``stick_within`` times the Coulomb cone."""
        m = self.model
        mu = m.contact.friction
        changed = False
        active = self.mode != FREE
        idx = np.flatnonzero(active)
        if idx.size:
            jn, jt, jt_norm = self._impulses(idx, grad)
            release = jn < 0.0
            mode = self.mode[idx]
            # a sticking contact whose friction would leave the Coulomb cone starts to slide
            slip = (mode == STICK) & ~release & (jt_norm > mu * jn * (1 + 1e-9) + 1e-12)
            vt = self._sliding_velocity(idx, x, x0, h)
            slow = np.linalg.norm(vt, axis=1) < _STICK_SPEED
            stopping, stopping_norm = self._stopping(idx, vt, h)
            # a sliding contact sticks where friction could stop it within the cone
            reverse = (mode == SLIDE) & ~release & (mu > 0.0) & (
                slow | (stopping_norm <= stick_within * mu * jn))
            if release.any():
                self._free(idx[release])
                changed = True
            if slip.any():
                s = idx[slip]
                self.mode[s] = SLIDE
                # it slides the way the constraint was holding it back from
                self.friction[s] = mu * jn[slip, None] * (-jt[slip] / jt_norm[slip, None])
                changed = True
            if reverse.any():
                self._stick(idx[reverse], x, vt[reverse], h)
                changed = True
            sliding = (mode == SLIDE) & ~release & ~reverse
            if sliding.any():
                s = idx[sliding]
                new = self._turned(stopping[sliding], stopping_norm[sliding], mu * jn[sliding])
                old = self.friction[s]
                # a change dL of the friction term shifts the particle by about dL / m
                shift_speed = np.linalg.norm(new - old, axis=1) / (m.mass[s] * h)
                moved = shift_speed > _FRICTION_SHIFT_SPEED
                self.friction[s] = new
                changed |= bool(moved.any())
        return changed

    def clip(self, x, x0):
        """Free particles that x puts inside a collider onto its surface, in place.

        Newton's trial points pass through here, so no iterate is ever inside: a particle
        projected out after the solve instead would load its springs with nothing to
        balance them (stiff springs, K = 2e5 N/m at 0.05 s, gained 9e5 J that way).
        """
        phi, which = self.distances(x, x0)
        # ``press`` at the accepted trial point reads these instead of measuring again
        self._clipped = (x, phi, which)
        inside = (phi < 0.0) & (self.mode == FREE) & ~self.fixed
        if not inside.any():
            return
        phi[inside] = 0.0  # now on the surface
        for c, collider in enumerate(self.model.colliders):
            sel = np.flatnonzero(inside & (which == c))
            if sel.size:
                x[sel] = collider.closest_point(x[sel])

    def press(self, x, x0, grad, h, speed) -> bool:
        """Make contacts of the free particles on a surface that E presses into it by more
        than ``speed`` (m/s of the particle's velocity); True if there were any.

        Where x is the last point ``clip`` returned, its distances are reused: only contacts
        move between the two (onto their surfaces), and press looks at free particles alone."""
        if self._clipped is not None and self._clipped[0] is x:
            phi, which = self._clipped[1], self._clipped[2]
        else:
            phi, which = self.distances(x, x0)
        on = np.flatnonzero((self.mode == FREE) & (phi <= _SURFACE) & ~self.fixed)
        if not on.size:
            return False
        pressed = np.zeros(on.size, dtype=bool)
        for c, collider in enumerate(self.model.colliders):
            sel = which[on] == c
            if sel.any():
                ids = on[sel]
                inward = np.einsum("ij,ij->i", grad[ids], collider.normals(x[ids]))
                pressed[sel] = inward * self._inv_mass[ids] > speed * h
        if not pressed.any():
            return False
        ids = on[pressed]
        self._add(ids, which[ids], x0, (x - x0) / h, h)
        return True

    def release(self, grad, h, speed) -> bool:
        """Free the contacts whose normal impulse pulls by more than ``speed`` (m/s of the
        particle's velocity); True if there were any.  At most ``_MAX_RELEASES`` times a
        step: freeing some can make their neighbours pull in turn."""
        if self.releases >= _MAX_RELEASES:
            return False
        idx = np.flatnonzero(self.mode != FREE)
        if not idx.size:
            return False
        jn, _jt, _ = self._impulses(idx, grad)
        pulling = idx[-jn * self._inv_mass[idx] > speed * h]
        if not pulling.size:
            return False
        self._free(pulling)
        self.released[pulling] = True
        self.releases += 1
        return True

    # --- the step ----------------------------------------------------------------------
    def residual_speed(self, grad, h) -> float:
        """Largest unbalanced momentum per mass (m/s) over the unconstrained directions."""
        return unbalanced_per_mass(grad, self._inv_mass, self.mode, self.normal) / h

    def curved_sliding(self) -> bool:
        return bool((self.mode == SLIDE).any()) and any(
            c.kind != "plane" for c in self.model.colliders)

    def apply_restitution(self, v0, v) -> int:
        """Set the normal velocity of the contacts' fast impacts to -e v_approach, with Coulomb
        friction on that restitution impulse; returns the number of contacts.

        The approach speed is each particle's normal velocity at the start of the step,
        v0 . n, as in every integrator: the impulse of the solve also carries the momentum
        of the body behind it and the step's own gravity (g h), neither of which may
        bounce.  With the free-flight approach v0 + h g instead, a resting particle was
        bounced at e g h every other step once g h exceeded restitution_threshold (dt above
        0.051 s): the resting cube chattered, and each kicked-up step lost its friction.
        It changes no position, so it cannot load a spring.

        Coulomb's law bounds the tangential impulse by mu times the whole normal impulse,
        the rebound's included, as in the explicit methods' impacts: the tangential velocity
        loses at most mu (vn_new - vn).  Without it the solve's friction saw only the
        inelastic part, and implicit Euler converged to another solution than the explicit
        methods' (the tilted drop: 0.13-0.17 % of the edge from their reference from 2 ms
        down, not shrinking; with it 7.7e-4, 4.0e-4 at 0.5, 0.25 ms: docs/implicit-contact.md).
        """
        contacts = np.flatnonzero(self.mode != FREE)
        if contacts.size:
            normal = self.normal[contacts]
            approach = np.minimum(np.einsum("ij,ij->i", v0[contacts], normal), 0.0)
            vn = np.einsum("ij,ij->i", v[contacts], normal)
            c = self.model.contact
            rebound = rebound_speeds(-approach, c.restitution, c.restitution_threshold)
            vn_new = np.where(rebound > 0.0, np.maximum(vn, rebound), vn)
            tangential = v[contacts] - vn[:, None] * normal
            speed = np.linalg.norm(tangential, axis=1)
            keep = 1.0 - coulomb_fractions(speed, vn_new - vn, c.friction)
            v[contacts] = keep[:, None] * tangential + vn_new[:, None] * normal
        return int(contacts.size)
