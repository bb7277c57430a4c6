"""The mouse as the user's hand on the jelly: grab, drag, throw, pin (Qt binding only).

An event filter on the 3D view's widget turns mouse events into ``Session`` calls; the
physics (the grab spring, pins) is the core's and the geometry (picking, the drag plane)
is ``render.picking``'s.  Left drag grabs with the Grab tool or with Ctrl held (so a
plain drag still turns the camera); a click pins or unpins with the Pin tool or with Alt
held.  The drag moves the hand in the plane through the grabbed particle facing the
camera, and tells the core the mouse's velocity, so the target glides between frames
and letting go throws the particle with it.

Motion is timed by the events' own timestamps (when the user moved, not when a busy event
loop got round to the event).  The target glides for at most one interval of the mouse's
own moves past the last one (then holds), and returns to the cursor after frames that
brought no move, so a slow frame neither fakes a stop nor carries the hand past the cursor.
"""
from __future__ import annotations

import collections

import numpy as np
from PySide6.QtCore import QEvent, QObject, Qt, Signal

from ..render.picking import drag_point, pick_particle

MODES = ("camera", "grab", "pin")
#: s of mouse motion the hand's velocity is measured over
VELOCITY_WINDOW = 0.08
#: s between the last move and the button's release (event times) after which the mouse
#: counts as held still, so the release throws nothing
STILL_AFTER = 0.06
#: frames the event loop runs without delivering a mouse move before the hand stops gliding
#: (about STILL_AFTER at 60 Hz; a slow mouse may skip a frame between moves)
STILL_FRAMES = 3
#: pixels a press may move before its release and still count as a click (selects a body)
CLICK_SLOP = 4.0
#: s of simulated time the hand follows through at the mouse's velocity before it opens:
#: the simulation lags the mouse by up to a frame or two, and a particle needs a few of the
#: grab spring's 1/omega = 2 h to take up the hand's speed (an instant release after a quick
#: flick threw nothing)
FOLLOW_THROUGH = 0.03


class HandController(QObject):
    """Binds the mouse on ``window.plotter``'s widget to ``window.session``'s hand."""

    changed = Signal(str)  # a status-bar message: grabbed, released, pinned ...

    def __init__(self, window):
        super().__init__(window)
        self.window = window
        self.mode = "camera"
        self.grabbing = False
        self._offset = np.zeros(3)   # particle minus cursor point at the grab (no jump)
        self._anchor = np.zeros(3)   # a point of the drag plane
        self._samples = collections.deque()  # (event time s, target m)
        self._gliding = False
        self._frames_since_move = 0
        self._throwing = None        # the particle of a release still following through
        self._press = None           # display point of a plain left press (a click selects)
        window.plotter.interactor.installEventFilter(self)

    # --- geometry ------------------------------------------------------------------------
    def _display(self, event):
        """VTK display coordinates (pixels from the lower left) of a mouse event."""
        widget = self.window.plotter.interactor
        ratio = widget.devicePixelRatioF()
        pos = event.position()
        return pos.x() * ratio, (widget.height() - pos.y()) * ratio

    def particle_at(self, event) -> int | None:
        w = self.window
        return pick_particle(w.plotter, w.view, *self._display(event), w.session.state.x)

    def _target(self, event) -> np.ndarray:
        return drag_point(self.window.plotter, *self._display(event), self._anchor) + self._offset

    @staticmethod
    def _event_time(event) -> float:
        """When the event happened (s, the window system's clock)."""
        return event.timestamp() * 1e-3

    def velocity(self) -> np.ndarray:
        """The hand's velocity (m/s) over the last VELOCITY_WINDOW of mouse motion."""
        samples = self._samples
        while len(samples) > 2 and samples[-1][0] - samples[1][0] > VELOCITY_WINDOW:
            samples.popleft()
        if len(samples) < 2:
            return np.zeros(3)
        (t0, p0), (t1, p1) = samples[0], samples[-1]
        if t1 - t0 < 1e-3:
            return np.zeros(3)
        return (p1 - p0) / (t1 - t0)

    def _held_still_before(self, t: float) -> bool:
        """The mouse rested before event time ``t``: no move for STILL_AFTER, and for half
        again its own last interval between moves (on a slow display events come a frame
        apart)."""
        if not self._samples:
            return True
        last = self._samples[-1][0]
        rhythm = last - self._samples[-2][0] if len(self._samples) > 1 else 0.0
        return t - last > max(STILL_AFTER, 1.5 * rhythm)

    # --- events ------------------------------------------------------------------------------
    def eventFilter(self, obj, event):
        kind = event.type()
        if kind == QEvent.MouseButtonPress and event.button() == Qt.LeftButton:
            mods = event.modifiers()
            if self.mode == "pin" or mods & Qt.AltModifier:
                return self._pin(event)
            if self.mode == "grab" or mods & Qt.ControlModifier:
                return self._grab(event)
            self._press = self._display(event)  # the camera turns; a click selects a body
        elif (kind == QEvent.MouseButtonRelease and self._press is not None
              and event.button() == Qt.LeftButton and not self.grabbing):
            press, self._press = self._press, None
            x, y = self._display(event)
            if abs(x - press[0]) <= CLICK_SLOP and abs(y - press[1]) <= CLICK_SLOP:
                self.select_at(event)
            return False
        elif kind == QEvent.MouseMove and self.grabbing:
            self._drag(event)
            return True
        elif kind == QEvent.MouseButtonRelease and self.grabbing and event.button() == Qt.LeftButton:
            moving = not self._held_still_before(self._event_time(event))
            self._drag(event, glide=FOLLOW_THROUGH if moving else None)
            self.release(follow_through=moving)
            return True
        return False

    def select_at(self, event) -> int | None:
        """Select the body under the cursor for the panels (None: not on a body)."""
        particle = self.particle_at(event)
        if particle is None:
            return None
        return self._select(particle)

    def _select(self, particle: int) -> int:
        window = self.window
        body = window.session.body_of_particle(particle)
        if body != window.session.selected_body:
            window.select_body(body)
        return body

    def _pin(self, event) -> bool:
        particle = self.particle_at(event)
        if particle is None:
            return False  # not on the body: the click goes to the camera
        self._select(particle)
        pinned = self.window.session.toggle_pin(particle)
        self.window.hand_moved()
        self.changed.emit(f"particle {particle} {'pinned' if pinned else 'unpinned'} "
                          f"({len(self.window.session.sim.pinned)} pinned)")
        return True

    def _grab(self, event) -> bool:
        particle = self.particle_at(event)
        if particle is None:
            return False
        self._select(particle)
        session = self.window.session
        x = session.state.x[particle].copy()
        self._anchor = x
        self._offset = np.zeros(3)
        self._offset = x - self._target(event)
        self._let_go()  # an earlier throw still following through ends now
        session.grab(particle, x)
        self.grabbing = True
        self._samples.clear()
        self._samples.append((self._event_time(event), x))
        self._gliding = False
        self._frames_since_move = 0
        self.window.hand_moved()
        self.changed.emit(f"grabbed particle {particle}: drag to pull, release to throw")
        return True

    def _drag(self, event, glide: float | None = None) -> None:
        """Move the hand to the cursor; it glides on at the mouse's velocity for ``glide`` s
        (default: the interval since the previous move, when the next move is due; the
        velocity is measured over at least that interval, so the glide goes at most about
        one move's length past the cursor)."""
        target = self._target(event)
        self._samples.append((self._event_time(event), target))
        velocity = self.velocity()
        self._gliding = bool(velocity.any())
        self._frames_since_move = 0
        if glide is None:
            interval = self._samples[-1][0] - self._samples[-2][0] if len(self._samples) > 1 else 0.0
            glide = max(interval, 0.0)
        self.window.session.move_grab(target, velocity, glide)
        self.window.hand_moved()

    def release(self, follow_through: bool = False) -> None:
        """Let go: the particle flies on with the velocity the hand gave it.  With
        ``follow_through`` (a button released while the mouse was moving) on a running
        simulation, the hand goes on at the mouse's velocity for FOLLOW_THROUGH of simulated
        time first: the core lets go at the step nearest that time, however long the
        frames are."""
        if not self.grabbing:
            return
        self.grabbing = False
        gliding, self._gliding = self._gliding, False
        session = self.window.session
        if follow_through and session.running and gliding:
            self._throwing = session.sim.grabbed
            session.release(after=FOLLOW_THROUGH)
            return
        self._let_go()

    def _let_go(self) -> None:
        """Open the hand now (also ends a throw's follow-through)."""
        session = self.window.session
        particle = session.sim.grabbed
        self._throwing = None
        if particle is None:
            return
        session.release()
        self._report_release(particle)

    def _report_release(self, particle: int) -> None:
        self.window.hand_moved()
        release = self.window.session.sim.last_release
        speed = float(np.linalg.norm(release.velocity)) if release is not None else 0.0
        self.changed.emit(f"released particle {particle} at {speed:.2f} m/s")

    def tick(self) -> None:
        """Once per frame: report a throw whose follow-through is over (a paused run lets go
        at once); a mouse that stopped stops the hand's glide."""
        if self._throwing is not None:
            session = self.window.session
            if session.sim.grabbed is None:
                particle, self._throwing = self._throwing, None
                self._report_release(particle)
            elif not session.running:
                self._let_go()
            return
        if not (self.grabbing and self._gliding):
            return
        self._frames_since_move += 1
        if self._frames_since_move >= STILL_FRAMES:
            # back onto the cursor's own point: the glide only bridged the frames between moves
            self.window.session.move_grab(self._samples[-1][1], (0.0, 0.0, 0.0))
            self._gliding = False
