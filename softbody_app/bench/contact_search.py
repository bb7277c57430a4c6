"""How much of implicit Euler's Newton work is the search for the contact set.

Each step of a run is solved as usual, then solved again from the same state with
the contact set the first solve ended with given from the start: the same modes,
normals, stick anchors and friction terms, no revisions and no cone solves.  The
second solve's Newton iterations are what the nonlinear solve alone costs once the
contacts are known; the rest of the first's are the active-set search.  Only steps
where both solves land on the same solution are compared; the others are counted.
The repeat is one solve (``ImplicitEuler._solve``), never split into substeps, and a
step that the run itself had to split is not compared (its counts are its last substep's).

``python -m softbody_app.bench.contact_search`` prints it for the two landings of
``scaling_cases`` (``contact_search_rows``) at n = 10, 20, 30; ``softbody bench --only perf``
includes it.
"""
from __future__ import annotations

import sys

import numpy as np

from ..core import Simulation, load_preset
from ..core.implicit_contacts import ActiveSet
from ..core.implicit_euler import ImplicitEuler
from .scaling_cases import LANDING, SCALING_CASES, case_values

#: the arrays that make up a contact set
CONTACT_FIELDS = ("mode", "normal", "anchor", "friction", "collider")


class GivenContacts(ActiveSet):
    """A contact set fixed in advance: seeding installs it, nothing revises it."""

    def __init__(self, model):
        super().__init__(model)
        self.given = {}

    def seed(self, x0, v0, xhat, h, correction=None):
        for name, value in self.given.items():
            getattr(self, name)[:] = value
        self.last_dt = h

    def revise(self, x, x0, grad, h, stick_within=1.0) -> bool:
        return False

    def enforce_cone(self, grad, x, x0, h) -> bool:
        return False

    def press(self, x, x0, grad, h, speed) -> bool:
        return False

    def release(self, grad, h, speed) -> bool:
        return False


def contact_search_cost(preset: str, values: dict, duration: float) -> dict:
    """Newton iterations per contact step of a run, as solved and with each step's final
    contact set given, over the steps where both land on the same solution (within ten
    times the Newton tolerance); how many steps land on different ones."""
    sim = Simulation.from_scene(load_preset(preset).with_values(
        {**values, "solver.integrator": "implicit-euler"}))
    solver, dt = sim.integrator, sim.dt
    given = ImplicitEuler(sim.model, solver.newton_tolerance, solver.max_newton_iterations,
                          solver.cg_tolerance, coarse_level=solver.coarse_level)
    given.contacts = GivenContacts(sim.model)
    agree = 10.0 * solver.newton_tolerance
    state = sim.state
    steps = int(round(duration / dt))
    searched = known = compared = elsewhere = split = 0
    for _ in range(steps):
        # the solver's warm start (its private last correction), so the repeat starts alike
        correction = None if solver._correction is None else solver._correction.copy()
        warm = state is solver._last_output
        result = solver.step(state, dt)
        if solver.last_step.get("substeps", 1) > 1:
            split += 1
        elif solver.last_step["contacts"]:
            given.contacts.given = {name: getattr(solver.contacts, name).copy()
                                    for name in CONTACT_FIELDS}
            given._correction = correction
            given._last_output = state if warm else None
            repeat = given._solve(state, dt, given.step_tolerance(dt))
            if (given.last_step["converged"]
                    and float(np.max(np.abs(repeat.x - result.x))) / dt <= agree):
                compared += 1
                searched += solver.last_step["newton_iterations"]
                known += given.last_step["newton_iterations"]
            else:
                # E is not convex where springs buckle: the same contact set can hold
                # another equilibrium of the step (or none the solve reaches), which says
                # nothing about the search
                elsewhere += 1
        state = result
    return {"n": values.get("body.n", 10), "steps": steps, "compared": compared,
            "elsewhere": elsewhere, "split": split, "newton_searched": searched / max(compared, 1),
            "newton_given": known / max(compared, 1)}


def contact_search_rows(sizes=(10, 20, 30), cases=("landing", "landing (same jelly)")):
    """``contact_search_cost`` of the scaling cases with contact."""
    rows = []
    for case in cases:
        preset, values, duration = SCALING_CASES[case]
        for n in sizes:
            values_n = {**case_values(values, n), "body.n": n, "solver.dt": 1 / 60}
            rows.append({"case": case, **contact_search_cost(preset, values_n, duration)})
    return rows


def format_contact_search(rows) -> str:
    """The table; with a ``case`` column where the rows name their case."""
    cased = any("case" in r for r in rows)
    lines = [("| case " if cased else "") + "| n | contact steps compared | Newton per contact step "
             "| with the contact set given | the search's share | steps that found another solution |",
             ("|---" if cased else "") + "|---|---|---|---|---|---|"]
    for r in rows:
        share = 1.0 - r["newton_given"] / r["newton_searched"] if r["compared"] else float("nan")
        lines.append((f"| {r.get('case', '')} " if cased else "") +
                     f"| {r['n']} | {r['compared']} | {r['newton_searched']:.2f} | {r['newton_given']:.2f} | "
                     f"{100 * share:.0f} % | {r['elsewhere']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    args = argv if argv is not None else sys.argv[1:]
    sizes = tuple(int(a) for a in args) or (10, 20, 30)
    print(format_contact_search(contact_search_rows(sizes)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
