"""Per-step cost of body-on-body contact: one default cube against two in contact (issue 22).

``python -m softbody_app.bench.body_contact`` (or ``softbody bench --only bodies``) times,
for each explicit integrator at its default dt, a step of one default cube (10^3 particles)
resting on the plane and a step of two default cubes stacked on the plane (the top one
dropped 1 cm onto the bottom one and settled for a second before timing), and prints ms per
step, their ratio (target: at most 2.5, the issue's) and the share of the two-cube step spent in
body contact (broad phase, narrow phase and response).  Two stacks: the top cube offset by
(0.5, 0, 0.3) m, and aligned with the bottom one (its bottom particles on the bottom cube's
top particles: the most contacts, and the vertex-on-vertex pairs).  Times are process CPU
time, not wall time, so that other work on a shared host counts less.
"""
from __future__ import annotations

import statistics
import time
import tomllib

from ..core import Simulation, build_model, scene_from_dict
from ..core.body_contact import BodyContact

#: (integrator, dt s): the explicit methods at their default steps
INTEGRATORS = (("explicit-euler", 0.001), ("midpoint", 0.001), ("rk4", 0.002))
TARGET_RATIO = 2.5
PLANE_TOP = -1.0  # m, the reference plane
SIZE = 4.0        # m, the default cube's edge


def _cube(center) -> str:
    return f'\n[[bodies]]\nshape = "cube"\nn = 10\nsize = {SIZE}\ncenter = {list(center)}\n'


def scenes() -> dict:
    """name -> scene: one cube on the plane, and the two stacks (1 cm gaps: they land at once)."""
    plane = '[[colliders]]\ntype = "plane"\n'
    bottom = _cube((0.0, PLANE_TOP + SIZE / 2 + 0.01, 0.0))
    out = {"one cube": plane + bottom}
    for name, (dx, dz) in (("two cubes, offset", (0.5, 0.3)), ("two cubes, aligned", (0.0, 0.0))):
        out[name] = plane + bottom + _cube((dx, PLANE_TOP + 1.5 * SIZE + 0.02, dz))
    return {name: scene_from_dict(tomllib.loads(text)) for name, text in out.items()}


class _ContactClock:
    """Adds up the CPU time spent in ``BodyContact.resolve`` while installed."""

    def __init__(self):
        self.seconds = 0.0
        self._original = BodyContact.resolve

    def __enter__(self):
        clock = self

        def timed(contact, *args, **kwargs):
            start = time.process_time()
            try:
                return clock._original(contact, *args, **kwargs)
            finally:
                clock.seconds += time.process_time() - start

        BodyContact.resolve = timed
        return self

    def __exit__(self, *exc):
        BodyContact.resolve = self._original


def time_steps(scene, integrator: str, dt: float, settle: float = 1.0, windows: int = 3,
               window_steps: int | None = None) -> dict:
    """ms per step (median of ``windows`` windows) after ``settle`` s, and body contact's share."""
    sim = Simulation(build_model(scene), integrator, dt)
    sim.step(max(1, int(round(settle / dt))))
    steps = window_steps or max(100, int(round(0.3 / dt)))
    walls, shares = [], []
    for _ in range(windows):
        with _ContactClock() as clock:
            start = time.process_time()
            sim.step(steps)
            wall = time.process_time() - start
        walls.append(wall / steps * 1e3)
        shares.append(clock.seconds / wall)
    body_contact = sim.integrator.body_contact
    return {"ms": statistics.median(walls), "share": statistics.median(shares),
            "contacts": body_contact.contacts if body_contact else 0,
            "passes": body_contact.passes if body_contact else 0}


def run_body_contact_bench(quick: bool = False) -> list:
    """One row per (integrator, stack): ms per step of one cube and of the stack, ratio, share."""
    settle, windows = (0.5, 1) if quick else (1.0, 3)
    rows = []
    all_scenes = scenes()
    for integrator, dt in INTEGRATORS:
        # warm-up: numba's compiled kernels load on first use, not inside a timed window
        time_steps(all_scenes["two cubes, offset"], integrator, dt, settle=0.0, windows=1,
                   window_steps=5)
        one = time_steps(all_scenes["one cube"], integrator, dt, settle, windows)
        for name in ("two cubes, offset", "two cubes, aligned"):
            two = time_steps(all_scenes[name], integrator, dt, settle, windows)
            rows.append({"integrator": integrator, "dt": dt, "stack": name, "one_ms": one["ms"],
                         "two_ms": two["ms"], "ratio": two["ms"] / one["ms"],
                         "contact_share": two["share"], "contacts": two["contacts"],
                         "passes": two["passes"]})
    return rows


def format_body_contact_bench(rows) -> str:
    lines = ["# Body contact: two default cubes in contact against one (ms per step)", "",
             f"Target: two cubes at most {TARGET_RATIO:g}x one cube per step, every explicit "
             "integrator (issue 22). Contact share: the two-cube step's time in body contact.", "",
             "| integrator | dt (s) | stack | one cube (ms) | two cubes (ms) | ratio | "
             "body-contact share | contacts | passes | target |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ok = "ok" if r["ratio"] <= TARGET_RATIO else "MISSED"
        lines.append(f"| {r['integrator']} | {r['dt']:g} | {r['stack']} | {r['one_ms']:.3f} | "
                     f"{r['two_ms']:.3f} | {r['ratio']:.2f} | {100 * r['contact_share']:.0f} % | "
                     f"{r['contacts']} | {r['passes']} | {ok} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import sys

    print(format_body_contact_bench(run_body_contact_bench(quick="--quick" in sys.argv)))
