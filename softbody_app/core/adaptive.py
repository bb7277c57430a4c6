"""Embedded explicit Runge-Kutta pairs with error control: Dormand-Prince 5(4) and DOP853.

``DormandPrince.step(state, dt)`` (and ``Dop853``'s) covers exactly ``dt`` seconds in as many internal steps
as the tolerances need, each at most ``dt`` long: the simulation's dt is the first trial
step and an upper bound, and every step of the caller (a saved frame, a GUI frame) lands on
its time.  The controller's proposal is kept across calls, so a clipped last step does not
shrink the next one.  The constants, the error norm and the contact rule (an impact inside
a step is located, not smeared into the next error estimate) and why: docs/adaptive.md.

Tableau, error coefficients and dense output: Dormand and Prince (1980); Hairer, Norsett
and Wanner, "Solving ODEs I", section II.5 and the DOPRI5 code; the same numbers as
``scipy.integrate.RK45``.  DOP853's: ``dop853_tableau``.
"""
from __future__ import annotations

import numpy as np

from . import dop853_tableau
from .adaptive_kernels import combine, dense_value, error_norm, stage_argument, stiffness_ratio, sum_of_squares
from .contact import TOUCH_DISTANCE, constrain_accelerations, resolve_contacts
from .contact_kernels import PLANE, SPHERE
from .errors import StepSizeUnderflow
from .explicit import _ExplicitMethod
from .model import State

C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0])
A = [np.array(r, dtype=float) for r in (
    [],
    [1 / 5],
    [3 / 40, 9 / 40],
    [44 / 45, -56 / 15, 32 / 9],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
    [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84],
)]
#: fifth-order weights (= the last row of A: first same as last)
B = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0.0])
#: B minus the embedded fourth-order weights: h sum E_j k_j estimates the local error
E = np.array([-71 / 57600, 0.0, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40])
#: continuous extension (Shampine, 1986): y(t0 + s h) = y0 + h sum_j (P @ [s, s^2, s^3, s^4])_j k_j
P = np.array([
    [1, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
    [0, 0, 0, 0],
    [0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799],
    [0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
    [0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632],
    [0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
    [0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423],
])

#: the step-size controller (Hairer's codes; docs/adaptive.md): the new step is
#: h * SAFETY / err^alpha * err_old^beta, its ratio to h kept in [fac_min, fac_max]; the
#: per-method constants (alpha, beta, fac_min, fac_max) are class attributes
SAFETY = 0.9
#: the smallest ratio new/old of a rejected first trial step (dt, a guess)
FIRST_STEP_FAC_MIN = 1e-3
#: err_old never below this: a nearly exact step must not make the next one jump
ERR_OLD_FLOOR = 1e-4
#: Hairer's stiffness test: h |lambda| above the method's ``stiff_boundary`` (a little inside
#: its stability boundary on the negative real axis) in STIFF_STEPS accepted steps of a row
#: means stability, not accuracy, limits the step; NONSTIFF_STEPS below it clear the count
STIFF_STEPS = 15
NONSTIFF_STEPS = 6
#: s: a step this short means the controller cannot meet the tolerance (``StepSizeUnderflow``)
MIN_STEP = 1e-12
#: an impact whose position correction exceeds the tolerance is located at most this many
#: times per step (secant on the signed distance); after that the step is taken as it is
MAX_EVENT_RETRIES = 8
#: a located step is at least this fraction of the step it replaces
MIN_EVENT_FRACTION = 1e-3

#: s per unit rtol: the contact friction's relaxation time is this times rtol.  The
#: fixed-step rule stops a touching particle's sliding within the step, which makes the
#: right-hand side depend on h where the embedded estimate cannot see it; a time set by the
#: tolerance instead keeps it one ODE for every step, whose first-order friction error in
#: that time then follows the request (docs/adaptive.md)
FRICTION_TIME_PER_RTOL = 10.0

DEFAULT_RTOL = 1e-6


def tolerances(rtol: float = DEFAULT_RTOL, atol=None) -> tuple[float, float, float]:
    """(rtol, atol_x in m, atol_v in m/s); atol: a float for both halves, a pair, or None
    (rtol's value in m and m/s: one number asks for an accuracy)."""
    if atol is None:
        atol = rtol
    if isinstance(atol, (tuple, list, np.ndarray)):
        atol_x, atol_v = (float(a) for a in atol)
    else:
        atol_x = atol_v = float(atol)
    for name, value in (("rtol", rtol), ("atol", atol_x), ("atol", atol_v)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name}: must be a number > 0 (got {value!r})")
    return float(rtol), atol_x, atol_v


class EmbeddedRungeKutta(_ExplicitMethod):
    """An explicit pair with FSAL whose last stage argument is the solution y1.

    ``rows``: the tableau rows of stages 1..S-1 (the last one is the weights B); a subclass
    gives them and its error norm (``_error``) and controller constants.
    rtol (dimensionless) and atol (m for positions, m/s for velocities; ``tolerances``)
    set the error per step: Hairer's RMS norm of the embedded estimate is kept <= 1.
    ``counters`` holds the accepted and rejected steps, the last step's size (s) and error
    norm, the impacts located (``event_retries``) and ``stiffness_warning`` (None until
    the stiffness test fires, then one sentence).
    """

    name = ""
    order = 0
    adaptive = True
    P = None  # the continuous extension's coefficients, where the pair has one
    rows: list = []
    stages = 0
    alpha = beta = 0.0
    fac_min, fac_max = 0.2, 10.0
    stiff_boundary = 0.0

    def __init__(self, model, rtol: float = DEFAULT_RTOL, atol=None, min_step: float | None = None):
        super().__init__(model)
        self.rtol, self.atol_x, self.atol_v = tolerances(rtol, atol)
        #: s: the time in which the contact friction stops a touching particle's sliding, for
        #: every stage and every step alike (``FRICTION_TIME_PER_RTOL``)
        self.friction_time = FRICTION_TIME_PER_RTOL * self.rtol
        self.min_step = MIN_STEP if min_step is None else float(min_step)
        n = 3 * model.num_particles
        self._half = n
        self.k = np.zeros((self.stages, 2 * n))
        self.y0 = np.zeros(2 * n)
        self.y1 = np.zeros(2 * n)
        self.y_prev = np.zeros(2 * n)  # the stage before the last, for the stiffness test
        self.y_stage = np.zeros(2 * n)
        self.scratch = np.zeros(2 * n)
        self.scratch_low = np.zeros(2 * n)
        self.zeros = np.zeros(2 * n)
        self._accel_views = [self.k[s, n:].reshape(-1, 3) for s in range(self.stages)]
        self.h = None  # the controller's proposal (s); None: the caller's dt
        self.err_old = ERR_OLD_FLOOR
        self._fsal_state = None  # the State whose k[0] is k[-1] of the step that made it
        #: k[0] holds the slope at y0 (with contact: it depends on y0 alone, not on the step,
        #: so a rejected or located attempt and a step that ended without an impact keep it)
        self._k0_ready = False
        self._impacts = 0  # impacts the last accepted step's check resolved
        #: the colliders whose contact forces depend on the stage alone (the bowl's reach also
        #: reads the step's start), so that the last stage's slope is the next step's first
        self._fsal_contact = all(c.kernel[0] in (PLANE, SPHERE) for c in model.colliders)
        self._stiff = 0
        self._nonstiff = 0
        #: keep the last accepted step's stages for ``dense_output`` (a copy per step: off by default)
        self.keep_dense = False
        self._dense = None  # (t0, h, y0, k) of the last accepted step
        self.counters = {"steps": 0, "rejected_steps": 0, "event_retries": 0,
                         "last_dt": None, "last_error": None,
                         "stiffness_warning": None}

    # --- one Runge-Kutta attempt ---------------------------------------------------------
    def _evaluate(self, s: int, y, x0, h: float) -> None:
        """k[s] = (v, a(x, v)) at the stage argument y, with the contact forces of every stage;
        their friction stops sliding within ``friction_time``, whatever the step h."""
        n = self._half
        x = y[:n].reshape(-1, 3)
        v = y[n:].reshape(-1, 3)
        self.accel.into(x, v, self._accel_views[s])
        if self.model.colliders:
            constrain_accelerations(self.model, x, v, self._accel_views[s], x0, self.friction_time)

    def _attempt(self, h: float, x0) -> float:
        """The stages of one step of h from self.y0 (k[0] already set); y1 gets the
        fifth-order solution; returns the error norm."""
        k = self.k
        last = self.stages - 1
        if self.model.colliders and not self._k0_ready:
            k[0, :self._half] = self.y0[self._half:]
            self._evaluate(0, self.y0, x0, h)
            self._k0_ready = True
        for s in range(1, self.stages):
            out = self.y1 if s == last else (self.y_prev if s == last - 1 else self.y_stage)
            stage_argument(self.y0, k, self.rows[s], h, out, k[s])
            self._evaluate(s, out, x0, h)
        return self._error(h)

    def _error(self, h: float) -> float:
        raise NotImplementedError

    # --- contact inside a step -------------------------------------------------------------
    def _impact_check(self, state: State, h: float):
        """(x, v, h_retry, h_cross): the state after the end-of-step impacts, and (None, None);
        or where an impact's position correction is larger than the tolerance, the step to
        retry with and the one to take after it.  The first touch is located by a secant on the
        signed distance: the retried step ends half a tolerance above the surface and the next
        one, of h_cross, crosses it by less than a tolerance, so that no stage of a long step
        sees the contact switch on; a particle already that close gets a retried step that ends
        half a tolerance past the touch (h_cross None)."""
        n = self._half
        x1 = self.y1[:n].reshape(-1, 3)
        v1 = self.y1[n:].reshape(-1, 3)
        x = x1.copy()
        v = v1.copy()
        # the approach is the velocity at the step's end, within the tolerance of the touch
        # (the fixed-step rule's v0 is up to a whole step of gravity off), and the tangential
        # "no creep" shift is over the time in contact, which a located impact makes ~0
        impacts = resolve_contacts(self.model, state.x, v1, x, v, 0.0)
        self._impacts = impacts
        if not impacts:
            return x, v, None, None
        moved = np.abs(x - x1)
        limit = self.atol_x + self.rtol * np.abs(x1)
        over = (moved > limit).any(axis=1)
        if not over.any():
            return x, v, None, None
        margin = 0.5 * self.atol_x
        past, before, cross = 1.0, None, None
        for collider in self.model.colliders:
            phi0 = collider.signed_distance(state.x[over], state.x[over])
            phi1 = collider.signed_distance(x1[over], state.x[over])
            crossing = (phi1 < 0) & (phi0 > 0) & np.isfinite(phi0) & np.isfinite(phi1)
            if crossing.any():
                closing = phi0[crossing] - phi1[crossing]  # m over the step
                first = int(np.argmin((phi0[crossing] + margin) / closing))
                fraction = float((phi0[crossing][first] + margin) / closing[first])
                if fraction < past:
                    past = fraction
                    before = float((phi0[crossing][first] - margin) / closing[first])
                    cross = 1.8 * margin * h / float(closing[first])
        if past >= 1.0:  # no crossing to locate (it started inside): shrink instead
            return x, v, 0.5 * h, None
        if before is not None and before > MIN_EVENT_FRACTION:
            return x, v, h * min(before, 0.9), cross
        return x, v, h * min(max(past, MIN_EVENT_FRACTION), 0.9), None

    def _touch_event(self, state: State, h: float):
        """(h_before, h_cross) for the first particle that starts the attempted step of h clear
        of a collider and ends it touching (its contact force switches on inside the step, a
        jump the embedded estimate sees as a large error), located by a secant on the signed
        distance as an impact is; None when no particle does."""
        n = self._half
        x1 = self.y1[:n].reshape(-1, 3)
        if not np.isfinite(x1).all():
            return None
        margin = 0.5 * self.atol_x
        best = None
        for collider in self.model.colliders:
            phi0 = collider.signed_distance(state.x, state.x)
            phi1 = collider.signed_distance(x1, state.x)
            crossing = (phi0 > margin) & (phi1 <= TOUCH_DISTANCE) & np.isfinite(phi0) & np.isfinite(phi1)
            if crossing.any():
                closing = phi0[crossing] - phi1[crossing]  # m over the step
                fraction = (phi0[crossing] - margin) / closing
                first = int(np.argmin(fraction))
                if best is None or fraction[first] < best[0]:
                    best = (float(fraction[first]), 1.8 * margin * h / float(closing[first]))
        if best is None or best[0] <= MIN_EVENT_FRACTION:
            return None
        return h * min(best[0], 0.9), best[1]

    # --- the caller's step -----------------------------------------------------------------
    def step(self, state: State, dt: float, max_step: float | None = None) -> State:
        """Advance exactly ``dt`` s in error-controlled steps of at most ``max_step`` s
        (default dt); a last step cut short to land on dt leaves the proposal as it was."""
        n = self._half
        bound = dt if max_step is None else max_step
        h = bound if self.h is None else min(self.h, bound)
        start, done = state.t, 0.0
        t = start
        counters = self.counters
        self.y0[:n] = state.x.ravel()
        self.y0[n:] = state.v.ravel()
        # first same as last: the last stage of the previous step is this one's first,
        # unless the hand, an impact or a bowl (its reach reads the step's start) changed it
        fsal = self._fsal_state is state and self.accel.grab is None
        if not self.model.colliders and not fsal:
            self.k[0, :n] = self.y0[n:]
            self._evaluate(0, self.y0, state.x, h)
        self._k0_ready = fsal or not self.model.colliders
        smooth = not self.model.colliders and self.body_contact is None
        rejected_last = False
        retries = 0
        pending_cross = None  # the step that crosses a located touch, after the one before it
        while done < dt:
            remaining = dt - done
            clipped = h >= remaining * (1.0 - 1e-9)
            h_try = remaining if clipped else h
            err = self._attempt(h_try, state.x)
            if not np.isfinite(err):
                err = np.inf
            x = v = None
            if err <= 1.0:
                x, v, h_event, h_cross = (self._impact_check(state, h_try) if self.model.colliders
                                          else (None, None, None, None))
                if h_event is not None and retries < MAX_EVENT_RETRIES and h_event >= self.min_step:
                    retries += 1
                    counters["event_retries"] += 1
                    h, pending_cross = h_event, h_cross
                    continue
            if err <= 1.0:
                factor_11 = err ** self.alpha
                factor = factor_11 / self.err_old ** self.beta
                factor = min(1.0 / self.fac_min, max(1.0 / self.fac_max, factor / SAFETY))
                h_new = h_try / factor
                if rejected_last:
                    h_new = min(h_new, h_try)
                if pending_cross is not None:  # the step before a located touch: cross it next
                    h_new, pending_cross = max(pending_cross, self.min_step), None
                elif clipped:  # a step cut short to land on the caller's time keeps the proposal
                    h_new = max(h_new, h)
                self.err_old = max(err, ERR_OLD_FLOOR)
                if not clipped and h_try < 0.99 * bound:  # a step the controller chose
                    self._stiffness_test(h_try)
                if self.keep_dense:
                    self._keep_dense(t, h_try)
                counters["steps"] += 1
                counters["last_dt"] = float(h_try)
                counters["last_error"] = float(err)
                rejected_last = False
                retries = 0
                h = min(h_new, bound)
                done = dt if clipped else done + h_try
                t = start + done
                if smooth:  # no impacts: y1 becomes the next y0 in place, FSAL, no State yet
                    self.accel.pins.hold(self.y1[:n].reshape(-1, 3), self.y1[n:].reshape(-1, 3),
                                         self.y0[:n].reshape(-1, 3))
                    self.y0, self.y1 = self.y1, self.y0
                    self.k[0] = self.k[-1]
                    continue
                if x is None:
                    x = self.y1[:n].reshape(-1, 3).copy()
                    v = self.y1[n:].reshape(-1, 3).copy()
                if self.body_contact is not None:
                    pins = self.accel.pins
                    self.body_contact.resolve(state.x, state.v, x, v, h_try, pins.mask if pins else None)
                    if self.model.colliders:
                        resolve_contacts(self.model, state.x, state.v, x, v, h_try)
                self.accel.pins.hold(x, v, state.x)
                state = State(x, v, t)
                # no impact changed y1: its last stage's slope is the next step's first
                reuse = (self._impacts == 0 and self._fsal_contact and self.body_contact is None)
                if reuse:
                    self.k[0] = self.k[-1]
                self._k0_ready = reuse
                if done < dt:
                    self.y0[:n] = state.x.ravel()
                    self.y0[n:] = state.v.ravel()
                    if not self.model.colliders:  # body impacts changed the state: no FSAL
                        self.k[0, :n] = self.y0[n:]
                        self._evaluate(0, self.y0, state.x, h)
                        self._k0_ready = True
            else:
                factor_11 = err ** self.alpha if np.isfinite(err) else np.inf
                # before the first accepted step the trial is the caller's guess (dt): shrink
                # as far as the estimate says, down to FIRST_STEP_FAC_MIN, not 1/5 at a time
                fac_min = FIRST_STEP_FAC_MIN if counters["steps"] == 0 else self.fac_min
                h = h_try / min(1.0 / fac_min, factor_11 / SAFETY)
                counters["rejected_steps"] += 1
                rejected_last = True
                pending_cross = None
                # a particle that touched inside the rejected step: retry up to just before the
                # touch (or the controller's proposal, if longer) and take a short step across it
                # next (measured: fewer evaluations than crossing it in the controller's step)
                event = self._touch_event(state, h_try) if self.model.colliders else None
                if event is not None and retries < MAX_EVENT_RETRIES:
                    retries += 1
                    counters["event_retries"] += 1
                    h, pending_cross = max(h, event[0]), event[1]
                if h < self.min_step:
                    raise StepSizeUnderflow(self.name, h, t, self.min_step)
        self.h = h
        if smooth:
            state = State(self.y0[:n].reshape(-1, 3).copy(), self.y0[n:].reshape(-1, 3).copy(), start + dt)
        self._fsal_state = state if smooth or self._k0_ready else None
        return state

    def _stiffness_test(self, h: float) -> None:
        """Hairer's test: h times the Lipschitz estimate from the last two stages (both at
        t + h) above the stability boundary, STIFF_STEPS times in a row, is stiffness."""
        if self.counters["stiffness_warning"] is not None:
            return
        lipschitz = stiffness_ratio(self.k[-1], self.k[-2], self.y1, self.y_prev)
        if h * lipschitz > self.stiff_boundary:
            self._nonstiff = 0
            self._stiff += 1
            if self._stiff >= STIFF_STEPS:
                self.counters["stiffness_warning"] = (
                    f"{self.name} is limited by stability, not by the tolerance (h |lambda| ~ "
                    f"{h * lipschitz:.3g} at its stability boundary for {STIFF_STEPS} steps in a row, "
                    f"h ~ {h:.3g} s): the scene is stiff; the implicit-euler integrator takes far larger steps")
        else:
            self._nonstiff += 1
            if self._nonstiff >= NONSTIFF_STEPS:
                self._stiff = 0

    def _keep_dense(self, t0: float, h: float) -> None:
        if self.P is None:
            return
        if self._dense is None:
            self._dense = [0.0, 0.0, np.empty_like(self.y0), np.empty_like(self.k)]
        self._dense[0], self._dense[1] = t0, h
        np.copyto(self._dense[2], self.y0)
        np.copyto(self._dense[3], self.k)

    def dense_output(self, t: float) -> State:
        """The state at time t (s) inside the last accepted step, from the continuous
        extension (fourth order, no contact impulses)."""
        if self.P is None:
            raise ValueError(f"dense_output: {self.name} has no continuous extension here")
        if self._dense is None:
            raise ValueError("dense_output: no step taken yet")
        t0, h, y0, k = self._dense
        s = (t - t0) / h
        if not -1e-9 <= s <= 1 + 1e-9:
            raise ValueError(f"t: must be in the last step [{t0:g}, {t0 + h:g}] s (got {t:g})")
        weights = self.P @ np.array([s, s * s, s ** 3, s ** 4])
        out = np.empty_like(y0)
        dense_value(y0, k, weights, h, out)
        n = self._half
        return State(out[:n].reshape(-1, 3), out[n:].reshape(-1, 3), t)


class DormandPrince(EmbeddedRungeKutta):
    """Dormand-Prince 5(4) with FSAL, PI step control and dense output.  Order 5."""

    name = "dopri5"
    order = 5
    C, B, E, P = C, B, E, P
    rows = A
    stages = 7
    # Hairer's DOPRI5: beta = 0.04 and alpha = 1/5 - 0.75 beta; the step may shrink to 1/5 or
    # grow tenfold; stability boundary on the negative real axis 3.31
    beta = 0.04
    alpha = 0.2 - 0.75 * beta
    fac_min, fac_max = 0.2, 10.0
    stiff_boundary = 3.25

    def _error(self, h: float) -> float:
        return error_norm(self.y0, self.y1, self.k, self.E, h, self.atol_x, self.atol_v, self.rtol,
                          self.scratch)


class Dop853(EmbeddedRungeKutta):
    """Hairer's DOP853: order 8 with the error estimators of orders 5 and 3.  Order 8.

    Twelve stages and the FSAL one; the error norm is Hairer's blend
    err5^2 / sqrt(err5^2 + 0.01 err3^2), which is the fifth-order estimate where both agree
    and stays honest where the fifth-order one happens to vanish.  No dense output here.
    """

    name = "dop853"
    order = 8
    rows = dop853_tableau.ROWS
    stages = 13
    E5, E3 = dop853_tableau.E5, dop853_tableau.E3
    P = None
    # Hairer's DOP853 constants but for beta: his code's plain I controller (beta = 0) keeps
    # rejecting steps at the stability limit; the PI value 0.04 damps that (docs/adaptive.md).
    # alpha = 1/8 - 0.2 beta; the step may shrink to 1/3 or grow sixfold
    beta = 0.04
    alpha = 1.0 / 8.0 - 0.2 * beta
    fac_min, fac_max = 0.333, 6.0
    stiff_boundary = 6.1

    def _error(self, h: float) -> float:
        combine(self.zeros, self.k, self.E5, h, self.scratch)
        combine(self.zeros, self.k, self.E3, h, self.scratch_low)
        err5 = sum_of_squares(self.scratch, self.y0, self.y1, self.atol_x, self.atol_v, self.rtol)
        err3 = sum_of_squares(self.scratch_low, self.y0, self.y1, self.atol_x, self.atol_v, self.rtol)
        if err5 == 0.0 and err3 == 0.0:
            return 0.0
        return err5 / np.sqrt((err5 + 0.01 * err3) * self.y0.size)
