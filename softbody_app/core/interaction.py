"""Interaction scripts: a timed list of what the user's hand does, to replay offscreen.

A script is TOML with one ``[[event]]`` table per action, in time order::

    [[event]]
    time = 0.5              # s of simulated time
    action = "grab"         # grab | drag | release | pin | unpin
    particle = 995          # grab, pin, unpin
    target = [0.0, 6.0, 0.0]  # m: grab, drag
    velocity = [0.0, 2.0, 0.0]  # m/s, optional (drag): the hand moves on at it
    glide = 0.016           # s, optional (drag): for this long, then holds still

``softbody render --script FILE`` replays one (``Simulation.play``) and the GUI's
File > Save interaction writes the one it recorded.  Each event applies at the step
nearest its time, before that step is taken.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from .errors import SceneError, shown
from .textfile import read_toml

ACTIONS = ("grab", "drag", "release", "pin", "unpin")
_KEYS = {"grab": ("particle", "target"), "drag": ("target",), "release": (),
         "pin": ("particle",), "unpin": ("particle",)}
#: a recorded script holds ~100 bytes per event; this is far more than any hand can record
MAX_SCRIPT_BYTES = 16 * 2 ** 20
_OPTIONAL = {"grab": ("stiffness",), "drag": ("velocity", "glide")}


@dataclass(frozen=True)
class Event:
    time: float                      #: s
    action: str                      #: one of ACTIONS
    particle: int | None = None
    target: tuple | None = None      #: m
    velocity: tuple | None = None    #: m/s (drag)
    stiffness: float | None = None   #: N/m (grab; default: the core's rule)
    glide: float | None = None       #: s (drag; default: until the next move)

    def as_dict(self) -> dict:
        out = {"time": self.time, "action": self.action}
        for key in ("particle", "target", "velocity", "stiffness", "glide"):
            value = getattr(self, key)
            if value is not None:
                out[key] = list(value) if isinstance(value, tuple) else value
        return out


def _number(path, value, low=None):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or (
            low is not None and value < low):
        allowed = f"a number >= {low:g}" if low is not None else "a finite number"
        raise SceneError(f"{path}: must be {allowed} (got {shown(value)})")
    return float(value)


def _vector(path, value):
    ok = (isinstance(value, (list, tuple)) and len(value) == 3
          and all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in value))
    if not ok:
        raise SceneError(f"{path}: must be a list of 3 finite numbers [x, y, z] (got {shown(value)})")
    return tuple(float(c) for c in value)


def event_from_dict(data, path: str, num_particles: int | None = None) -> Event:
    if not isinstance(data, dict):
        raise SceneError(f"{path}: must be a table (got {shown(data)})")
    action = data.get("action")
    if action not in ACTIONS:
        raise SceneError(f"{path}.action: must be one of {', '.join(ACTIONS)} (got {action!r})")
    allowed = ("time", "action") + _KEYS[action] + _OPTIONAL.get(action, ())
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise SceneError(f"{path}.{unknown[0]}: not a key of a {action} event (allowed: {', '.join(allowed)})")
    for key in ("time",) + _KEYS[action]:
        if key not in data:
            raise SceneError(f"{path}.{key}: missing (a {action} event needs {', '.join(('time',) + _KEYS[action])})")
    values = {"time": _number(f"{path}.time", data["time"], low=0.0), "action": action}
    if "particle" in data:
        p = data["particle"]
        top = None if num_particles is None else num_particles - 1
        if isinstance(p, bool) or not isinstance(p, int) or p < 0 or (top is not None and p > top):
            allowed = f"an integer in [0, {top}]" if top is not None else "an integer >= 0"
            raise SceneError(f"{path}.particle: must be {allowed} (got {p!r})")
        values["particle"] = int(p)
    for key in ("target", "velocity"):
        if key in data:
            values[key] = _vector(f"{path}.{key}", data[key])
    if "glide" in data:
        values["glide"] = _number(f"{path}.glide", data["glide"], low=0.0)
    if "stiffness" in data:
        values["stiffness"] = _number(f"{path}.stiffness", data["stiffness"], low=0.0)
        if values["stiffness"] == 0.0:
            raise SceneError(f"{path}.stiffness: must be a number > 0 N/m (got 0)")
    return Event(**values)


@dataclass
class InteractionScript:
    """Events in time order (ties keep their file order)."""

    events: list = field(default_factory=list)

    @classmethod
    def from_dict(cls, data, num_particles: int | None = None) -> "InteractionScript":
        if not isinstance(data, dict) or set(data) - {"event"}:
            extra = sorted(set(data) - {"event"}) if isinstance(data, dict) else ["?"]
            raise SceneError(f"{extra[0]}: unknown key (an interaction script holds [[event]] tables)")
        items = data.get("event", [])
        if not isinstance(items, list):
            raise SceneError(f"event: must be a list of [[event]] tables (got {shown(items)})")
        events = [event_from_dict(item, f"event[{i}]", num_particles) for i, item in enumerate(items)]
        for i in range(1, len(events)):
            if events[i].time < events[i - 1].time:
                raise SceneError(f"event[{i}].time: must not be before event[{i - 1}]'s "
                                 f"({events[i].time:g} < {events[i - 1].time:g} s)")
        return cls(events)

    def to_toml(self) -> str:
        lines = ["# softbody interaction script: replay with softbody render --script FILE"]
        for event in self.events:
            lines.append("")
            lines.append("[[event]]")
            for key, value in event.as_dict().items():
                if isinstance(value, str):
                    text = f'"{value}"'
                elif isinstance(value, list):
                    text = "[" + ", ".join(repr(float(v)) for v in value) + "]"
                else:
                    text = repr(value)
                lines.append(f"{key} = {text}")
        return "\n".join(lines) + "\n"

    def save(self, path) -> None:
        from ..fileio import write_text_atomic  # standard library only: no layer is crossed

        write_text_atomic(path, self.to_toml())  # a failed write leaves the old file whole

    @property
    def duration(self) -> float:
        return self.events[-1].time if self.events else 0.0


def load_script(path, num_particles: int | None = None) -> InteractionScript:
    """Read and validate an interaction script (SceneError naming the file and key)."""
    path = Path(path)
    data = read_toml(path, "script file", MAX_SCRIPT_BYTES)
    try:
        return InteractionScript.from_dict(data, num_particles)
    except SceneError as exc:
        raise SceneError(f"{path.name}: {exc}") from None


def apply_event(sim, event: Event) -> None:
    """Do what ``event`` says to a ``Simulation``."""
    if event.action == "grab":
        sim.grab(event.particle, event.target, event.stiffness)
    elif event.action == "drag":
        if sim.grabbed is not None:  # a drag after a release (or before a grab) moves nothing
            sim.move_grab(event.target, event.velocity or (0.0, 0.0, 0.0), event.glide)
    elif event.action == "release":
        sim.release()
    elif event.action == "pin":
        sim.pin([event.particle])
    else:
        sim.unpin([event.particle])


class ScriptPlayer:
    """Applies a script's events to a simulation as its time passes (``Simulation.play``)."""

    def __init__(self, script: InteractionScript):
        self.script = script
        self.next = 0  # index of the first event not yet applied

    def apply_due(self, sim) -> None:
        """Apply every event whose time is nearest this step's start or earlier."""
        events = self.script.events
        horizon = sim.time + 0.5 * sim.dt
        while self.next < len(events) and events[self.next].time < horizon:
            apply_event(sim, events[self.next])
            self.next += 1


class InteractionRecorder:
    """Collects what the GUI's hand does, with simulated times, as a script."""

    def __init__(self):
        self.events: list = []

    def clear(self) -> None:
        self.events = []

    def add(self, time: float, action: str, **values) -> None:
        clean = {k: (tuple(float(c) for c in v) if k in ("target", "velocity") else v)
                 for k, v in values.items() if v is not None}
        if "particle" in clean:
            clean["particle"] = int(clean["particle"])
        self.events.append(Event(float(time), action, **clean))

    def drop_last(self, action: str) -> None:
        """Forget the latest ``action`` event (a scheduled release that was replaced)."""
        for i in range(len(self.events) - 1, -1, -1):
            if self.events[i].action == action:
                del self.events[i]
                return

    def script(self) -> InteractionScript:
        # a scheduled release is recorded ahead of its time: time order, ties as recorded
        return InteractionScript(sorted(self.events, key=lambda event: event.time))
