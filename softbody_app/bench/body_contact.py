"""Per-step cost of body-on-body contact: bodies in contact against one body alone.

``python -m softbody_app.bench.body_contact`` (or ``softbody bench --only bodies``) times,
for each integrator at its default dt (implicit Euler at 1/60 s), a step of two scenes in
resting contact and a step of their bottom body alone on the plane, and prints ms per step,
their ratio and the share of the step spent in body contact (explicit methods: broad phase,
end-of-step impacts, swept passes and the energy check):

* ``two-cubes``: the preset (two default cubes, 10^3 particles each, the upper one turned
  25 degrees), its upper cube placed 5 mm above the lower one instead of 3 m, settled;
* ``stack-3``: three firm 1 m cubes (4^3 particles, K = 2e4 N/m) 5 mm apart on the plane,
  each turned 7 degrees from the one below: the scene of ``tests/contact_scenes.py``.

The target is the issue's: two bodies in contact cost at most 2.5 times one body per step.
A stack of k bodies gets k / 2 times that (the same cost per body), 3.75 for stack-3.
Times are process CPU time on one thread (``softbody bench`` pins it), medians of windows,
so that other work on a shared host counts less.
"""
from __future__ import annotations

import dataclasses
import statistics
import time
import tomllib

from ..core import Simulation, build_model, load_preset, scene_from_dict
from ..core.body_contact import BodyContact

#: (integrator, dt s): every integrator at its default step
INTEGRATORS = (("explicit-euler", 0.001), ("midpoint", 0.001), ("rk4", 0.002),
               ("implicit-euler", 1 / 60))
#: two bodies in contact against one, per step (the issue's bound)
TARGET_RATIO = 2.5
PLANE_TOP = -1.0  # m, the reference plane
GAP = 0.005       # m between the stacked bodies at the start


def two_cubes_scene():
    """The ``two-cubes`` preset with its upper cube 5 mm above the lower one (rotation kept)."""
    scene = load_preset("two-cubes")
    lower, upper = scene.bodies
    y = lower.center[1] + lower.size / 2 + GAP + upper.size / 2
    return scene.with_values({"bodies.1.center": [upper.center[0], y, upper.center[2]]})


def _firm_cube(y: float, rotation: float) -> str:
    springs = "".join(f"\n[bodies.springs.{kind}]\nstiffness = 2.0e4\ndamping = 60.0\n"
                      for kind in ("structural", "shear", "bending"))
    return (f'\n[[bodies]]\nshape = "cube"\nn = 4\nsize = 1.0\nmass = 1.0\n'
            f"center = [0.0, {y}, 0.0]\nrotation = {rotation}\n"
            f"rotation_axis = [0.0, 1.0, 0.0]\n" + springs)


def stack_scene(count: int = 3):
    """``count`` firm 1 m cubes 5 mm apart on the plane, restitution 0 between them."""
    text = '[[colliders]]\ntype = "plane"\n' + "".join(
        _firm_cube(PLANE_TOP + 0.5 + 1.005 * k + GAP, 7.0 * k) for k in range(count))
    text += "\n[body_contact]\nrestitution = 0.0\nfriction = 0.3\n"
    return scene_from_dict(tomllib.loads(text))


def scenes() -> dict:
    """name -> (scene in contact, its bottom body alone)."""
    out = {}
    for name, scene in (("two-cubes", two_cubes_scene()), ("stack-3", stack_scene(3))):
        out[name] = (scene, dataclasses.replace(scene, bodies=scene.bodies[:1]))
    return out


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


def time_steps(scene, integrator: str, dt: float, settle: float = 0.5, windows: int = 3,
               window_steps: int | None = None) -> dict:
    """ms per step (median of ``windows`` windows) after ``settle`` s, and body contact's share
    (explicit methods; None for implicit Euler, whose contact is inside its Newton solve)."""
    sim = Simulation(build_model(scene), integrator, dt)
    sim.step(max(1, int(round(settle / dt))))
    steps = window_steps or max(30, int(round(0.3 / dt)))
    walls, shares = [], []
    for _ in range(windows):
        with _ContactClock() as clock:
            start = time.process_time()
            sim.step(steps)
            wall = time.process_time() - start
        walls.append(wall / steps * 1e3)
        shares.append(clock.seconds / wall)
    body_contact = getattr(sim.integrator, "body_contact", None)
    return {"ms": statistics.median(walls),
            "share": statistics.median(shares) if body_contact is not None else None}


def run_body_contact_bench(quick: bool = False) -> list:
    """One row per (integrator, scene): ms per step of the bottom body alone and of the scene,
    their ratio, the target for the scene's bodies and body contact's share."""
    settle, windows = (0.2, 1) if quick else (0.5, 3)
    rows = []
    all_scenes = scenes()
    for integrator, dt in INTEGRATORS:
        # warm-up: numba's compiled kernels load on first use, not inside a timed window
        time_steps(all_scenes["stack-3"][0], integrator, dt, settle=0.0, windows=1,
                   window_steps=3)
        for name, (scene, alone) in all_scenes.items():
            one = time_steps(alone, integrator, dt, settle, windows)
            many = time_steps(scene, integrator, dt, settle, windows)
            bodies = len(scene.bodies)
            rows.append({"integrator": integrator, "dt": dt, "scene": name, "bodies": bodies,
                         "one_ms": one["ms"], "many_ms": many["ms"],
                         "ratio": many["ms"] / one["ms"],
                         "target": TARGET_RATIO * bodies / 2, "contact_share": many["share"]})
    return rows


def format_body_contact_bench(rows) -> str:
    lines = ["# Body contact: bodies in contact against one body alone (ms per step)", "",
             f"Target: two bodies in contact at most {TARGET_RATIO:g}x one body per step, every "
             "integrator; k bodies k/2 times that. Contact share: the step's time in body "
             "contact (explicit methods).", "",
             "| integrator | dt (s) | scene | one body (ms) | in contact (ms) | ratio | target | "
             "body-contact share | met |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ok = "ok" if r["ratio"] <= r["target"] else "MISSED"
        share = "-" if r["contact_share"] is None else f"{100 * r['contact_share']:.0f} %"
        lines.append(f"| {r['integrator']} | {r['dt']:.4g} | {r['scene']} | {r['one_ms']:.3f} | "
                     f"{r['many_ms']:.3f} | {r['ratio']:.2f} | {r['target']:.2f} | {share} | {ok} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import sys

    from ..core import parallel

    parallel.set_default_threads(1)  # as under ``softbody bench``
    print(format_body_contact_bench(run_body_contact_bench(quick="--quick" in sys.argv)))
