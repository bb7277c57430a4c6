"""The grab spring: the user's hand, a damped zero-rest-length spring from one particle
to a target point that moves with the hand.

``Simulation.grab`` attaches it, ``move_grab`` moves the target (optionally giving the
hand's velocity w, so that the target glides between the GUI's frames instead of
jumping once per frame), ``release`` removes it and the particle keeps its velocity.
The glide lasts at most ``glide`` s past the move (the GUI passes one interval of the
mouse's own events): then the hand holds still, so a stalled event loop that steps many
frames before the next move cannot carry the target far past the cursor.
With target position p(t) = p_set + w min(t - t_set, glide), particle x_p, velocity v_p:

  V(x) = k/2 |x_p - p|^2,  dV/dx_p = k (x_p - p),  d2V/dx_p^2 = k I,
  damper force -c (v_p - w)   (relative to the hand, so a steady drag has no lag).

The explicit methods add the force -dV/dx - c (v_p - w) to particle p; implicit Euler
adds to its incremental potential h^2 V plus the damper's dissipation potential
c h / 2 |dx_p - h w|^2 (dx = x - x0), whose gradient is h^2 k (x_p - p) + c h (dx_p - h w)
and whose Hessian is the diagonal block (h^2 k + c h) I at p, so a drag is as stable at
1/60 s as the body itself.  The target is taken at the end of each step
(``advance_to``).

Default stiffness (``default_grab_stiffness``): k = m_p / (4 h^2), with h = dt for the
explicit methods and h = min(dt, 1 ms) for implicit Euler: the particle alone would swing
about the target at omega = 1/(2 h), half a radian a step.  Default damping: half of
critical for the particle alone, c = sqrt(k m_p) (damping ratio 1/2): it follows a moved
target within a few steps with a 16 % overshoot.  Why these numbers: the particle's own
mode then has h lambda = -1/4 +- 0.43 i, well inside every explicit method's stability
region (explicit Euler's factor per step is 0.87 without any help from the body's
dampers), and the damper adds only omega h = 1/2 to the damping rate of the body's
fastest mode, which at the reference scene's stable steps (h lambda = -0.98 for explicit
Euler at 1 ms, -1.95 for RK4 at 2 ms) stays inside the regions (-2 and -2.79).  Critical
damping added twice that and took RK4 at 2 ms out.  Implicit Euler is stable at any k, so
a display-rate dt does not soften its hand: k = 250 kN/m for a 1 kg particle, as for
explicit Euler at its 1 ms default, and the whole default cube (1000 kg) would hang 4 cm
below it.  What else was tried, and a drag's cost: docs/interaction.md.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: s: the step below which the default stiffness grows as 1/dt^2 (see the module docstring)
STIFFNESS_STEP = 1e-3
#: (omega h)^2 of the default stiffness: omega h = 1/2
STIFFNESS_FACTOR = 0.25


#: damping ratio of the default grab damper
DAMPING_RATIO = 0.5


def default_grab_stiffness(mass: float, dt: float, implicit: bool = False) -> float:
    """N/m: k = STIFFNESS_FACTOR m / h^2 with h = dt, or for implicit Euler
    h = min(dt, STIFFNESS_STEP) (mass in kg, dt in s)."""
    h = min(float(dt), STIFFNESS_STEP) if implicit else float(dt)
    return STIFFNESS_FACTOR * float(mass) / (h * h)


def default_grab_damping(stiffness: float, mass: float) -> float:
    """N s/m: c = 2 DAMPING_RATIO sqrt(k m) (DAMPING_RATIO of critical for the particle alone)."""
    return 2.0 * DAMPING_RATIO * float(np.sqrt(stiffness * mass))


@dataclass(frozen=True)
class Release:
    """The hand opened: which particle, at what time (s), leaving at what velocity (3,) m/s."""

    particle: int
    time: float
    velocity: np.ndarray


class GrabSpring:
    """Particle ``particle`` pulled toward a target by stiffness k (N/m) and damper c (N s/m).

    The target is at ``target`` (3,) m at time ``time`` s and moves at ``velocity`` (3,) m/s
    for ``glide`` s (default: until the next move); ``position`` and ``hand_velocity`` are
    where the hand is and how it moves at the time of the last ``advance_to``.
    """

    def __init__(self, particle: int, target, stiffness: float, damping: float,
                 velocity=(0.0, 0.0, 0.0), time: float = 0.0, glide: float = np.inf):
        self.particle = int(particle)
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self.move(target, velocity, time, glide)

    def move(self, target, velocity=(0.0, 0.0, 0.0), time: float = 0.0,
             glide: float = np.inf) -> None:
        self.target = np.array(target, dtype=float).reshape(3)
        self.velocity = np.array(velocity, dtype=float).reshape(3)
        self.time = float(time)
        self.glide = float(glide)
        self.position = self.target.copy()
        self.hand_velocity = self.velocity.copy()

    def advance_to(self, t: float) -> None:
        """Put the target where the hand is at time t (s): gliding until ``glide`` s after
        the move, then still."""
        elapsed = min(max(t - self.time, 0.0), self.glide)
        self.position = self.target + self.velocity * elapsed
        self.hand_velocity = self.velocity if t - self.time < self.glide else np.zeros(3)

    # --- the term ----------------------------------------------------------------------
    def value(self, x) -> float:
        """V (J) at positions x (N, 3)."""
        d = x[self.particle] - self.position
        return 0.5 * self.stiffness * float(d @ d)

    def gradient(self, x) -> np.ndarray:
        """dV/dx_p (3,) N; the gradient is zero at every other particle."""
        return self.stiffness * (x[self.particle] - self.position)

    def hessian_block(self) -> np.ndarray:
        """d2V/dx_p^2 (3, 3) N/m; every other block is zero."""
        return self.stiffness * np.eye(3)

    def force(self, x, v) -> np.ndarray:
        """(3,) N on the particle: -dV/dx_p - c (v_p - w)."""
        return -self.gradient(x) - self.damping * (v[self.particle] - self.hand_velocity)

    def add_force(self, x, v, force) -> None:
        """force (N, 3) += the spring and damper force, in place."""
        force[self.particle] += self.force(x, v)

    # --- as a term of implicit Euler's incremental potential -----------------------------
    def incremental_value(self, x, x0, h) -> float:
        """h^2 V(x) + c h / 2 |dx_p - h w|^2 (kg m^2)."""
        slip = x[self.particle] - x0[self.particle] - h * self.hand_velocity
        return h * h * self.value(x) + 0.5 * self.damping * h * float(slip @ slip)

    def add_incremental(self, x, x0, h, grad) -> float:
        """grad += the gradient of ``incremental_value`` in place; returns the value."""
        slip = x[self.particle] - x0[self.particle] - h * self.hand_velocity
        grad[self.particle] += h * h * self.gradient(x) + self.damping * h * slip
        return h * h * self.value(x) + 0.5 * self.damping * h * float(slip @ slip)

    def incremental_hessian(self, h) -> float:
        """The Hessian's block at p is this times I: h^2 k + c h (kg)."""
        return h * h * self.stiffness + h * self.damping

    def line_ends(self, x) -> np.ndarray:
        """(2, 3): the particle and the target, for drawing the spring."""
        return np.stack([x[self.particle], self.position])
