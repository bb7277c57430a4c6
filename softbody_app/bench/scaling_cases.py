"""The scenes the implicit scaling bench and the contact-search bench both run.

``perf.implicit_scaling`` times them and ``contact_search.contact_search_rows`` re-solves
their contact steps; both import the cases from here so that neither imports the other.
What each case measures: docs/benchmarks.md.
"""
from __future__ import annotations

#: the perf bench's landing: the plane preset dropped from rest 0.35 m above the plane, 1 s
LANDING = ("plane", {"body.center": [0.0, 2.5, 0.0], "body.velocity": [0.0, 0.0, 0.0]}, 1.0)


def same_jelly_values(n: int) -> dict:
    """Scene values for the default 4 m, 1000 kg jelly on an n-lattice: particles of
    1000 / n^3 kg, springs and dampers scaled with the spacing, (10 - 1) / (n - 1) (a
    lattice's Young's modulus and viscosity go as K / spacing and D / spacing), so the
    material is the same at every n and h^2 k / m grows as n^2.  The tests build their
    same-jelly bodies from it too."""
    return {"body.n": n, "body.mass": 1000.0 / n ** 3,
            **{f"springs.{kind}.{term}": value * (10 - 1) / (n - 1)
               for kind in ("structural", "shear", "bending")
               for term, value in (("stiffness", 2000.0), ("damping", 60.0))}}


#: the scaling runs: a smooth solve without contact, the default scene's landing, the same
#: landing under a gravity that holds the weight's load on the springs at n = 10's, and the
#: same jelly cube on a finer lattice.  A case is (preset, values, duration); its values
#: are a dict, any entry of which may be a function of n, or a function of n giving the dict
SCALING_CASES = {
    # the free preset's spinning cube: no contact, every step a real Newton solve
    "spin": ("free", {}, 0.5),
    # the plane preset dropped from rest 0.35 m above the plane: impact, bounce, wobble
    "landing": LANDING,
    # the same drop under gravity 9.8 x 10 / n m/s^2: with 1 kg particles and the same springs a
    # column of n particles loads the springs under it in proportion to n g, so this holds the
    # weight's load at the default cube's while n grows (it also lands more gently); set
    # against the landing it separates the solver's own scaling from the harder, more
    # nonlinear problem that a heavier body is
    "landing (n g fixed)": (LANDING[0], {**LANDING[1], "world.gravity": lambda n: [0.0, -9.8 * 10 / n, 0.0]},
                            LANDING[2]),
    # the same drop of the same jelly on a finer lattice (``same_jelly_values``): its strains
    # are the default cube's at every n, and what grows is h^2 K / m, the stiffness of a
    # step: the linear solves' conditioning
    "landing (same jelly)": (LANDING[0], lambda n: {**LANDING[1], **same_jelly_values(n)}, LANDING[2]),
    # the same jelly with block Jacobi alone: what the two-level preconditioner buys
    "landing (same jelly), block Jacobi": (
        LANDING[0], lambda n: {**LANDING[1], **same_jelly_values(n), "solver.coarse_level": "off"}, LANDING[2]),
}


def case_values(values, n: int) -> dict:
    """A case's scene values at lattice size n (its functions of n evaluated)."""
    if callable(values):
        return values(n)
    return {key: value(n) if callable(value) else value for key, value in values.items()}
