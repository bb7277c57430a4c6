"""Cost to reach an error level, read off each method's measured cost-against-error curve.

A sweep gives a handful of (cost, error) points per method; comparing methods at fixed
error levels needs the cost *between* them.  Walking one method's runs by increasing cost,
the first run whose error is at or below the level and the cheaper run just before it
(still above the level) are joined by a straight line in log cost against log error, and
its crossing of the level is the cost.  Work-precision curves are close to power laws
(error ~ cost^-p for a method of order p at fixed work per step), which this line is
exact for.  Nothing is extrapolated: a level below every run's error is "not reached",
and a level the cheapest run already meets gets that run's cost, marked as an upper bound.
"""
from __future__ import annotations

import math

#: how a cost was found: between two runs, at the cheapest run (an upper bound), or not at all
INTERPOLATED, UPPER_BOUND, NOT_REACHED = "interpolated", "upper bound", "not reached"


def cost_at_error(points, level: float) -> tuple[float, str]:
    """(cost, how) at which a curve of (cost, error) points first reaches error <= level."""
    usable = sorted((c, e) for c, e in points
                    if c is not None and math.isfinite(c) and c > 0 and math.isfinite(e) and e > 0)
    for i, (cost, error) in enumerate(usable):
        if error <= level:
            if i == 0:
                return cost, UPPER_BOUND
            c0, e0 = usable[i - 1]
            # log-log line through (c0, e0) and (cost, error); e0 > level >= error
            f = math.log(level / e0) / math.log(error / e0)
            return math.exp(math.log(c0) + f * math.log(cost / c0)), INTERPOLATED
    return math.nan, NOT_REACHED


def method_points(rows, method, cost_key="cost_s_per_s") -> list[tuple[float, float]]:
    """The (cost, error) points of one method's measured runs; ``cost_key``: the row's
    column that is the cost (wall s per s, or rhs_evaluations, which repeat exactly)."""
    return [(float(r[cost_key]), r["error"]) for r in rows
            if r["method"] == method and r["status"] == "ok"
            and isinstance(r.get(cost_key), (int, float)) and not isinstance(r.get(cost_key), bool)]


def cheapest_at(rows, level: float, family: str, cost_key="cost_s_per_s") -> dict | None:
    """The method of ``family`` ("ours" or "scipy") that reaches ``level`` at the least cost.

    Returns {"method", "cost", "how"} or None when no method of the family reaches it.
    """
    best = None
    for method in dict.fromkeys(r["method"] for r in rows if r["family"] == family):
        cost, how = cost_at_error(method_points(rows, method, cost_key), level)
        if how != NOT_REACHED and (best is None or cost < best["cost"]):
            best = {"method": method, "cost": cost, "how": how}
    return best


def ratio_rows(rows, levels, cost_key="cost_s_per_s") -> list[dict]:
    """Per error level: our cheapest method and cost, SciPy's, and ours / SciPy."""
    out = []
    for level in levels:
        ours = cheapest_at(rows, level, "ours", cost_key)
        scipy = cheapest_at(rows, level, "scipy", cost_key)
        ratio = ours["cost"] / scipy["cost"] if ours and scipy else math.nan
        out.append({"level": level, "ours": ours, "scipy": scipy, "ratio": ratio})
    return out


def read_rows(path) -> list[dict]:
    """A bench ``work_precision.csv`` (or ``contact_precision.csv``) as rows with numbers."""
    import csv

    def number(text):
        try:
            value = float(text)
        except (TypeError, ValueError):
            return text
        return int(value) if value.is_integer() and "." not in text and "e" not in text.lower() else value

    with open(path, newline="") as f:
        return [{k: number(v) for k, v in r.items()} for r in csv.DictReader(f)]


def main(argv=None) -> int:
    """Print the ratio table (CPU cost, wall cost and rhs evaluations) of a work_precision.csv."""
    import sys

    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m softbody_app.bench.cost_curves work_precision.csv", file=sys.stderr)
        return 2
    rows = read_rows(argv[0])
    levels = [10.0 ** -k for k in range(2, 9)]
    print("| error level | ours (CPU cost) | SciPy (CPU cost) | ours / SciPy evaluations | "
          "ours / SciPy CPU | ours / SciPy wall |")
    print("|---|---|---|---|---|---|")
    # a CSV of before CPU time was timed has no wall_cost_s_per_s: its cost column was wall
    wall_key = "wall_cost_s_per_s" if rows and "wall_cost_s_per_s" in rows[0] else "cost_s_per_s"
    for r, e, w in zip(ratio_rows(rows, levels), ratio_rows(rows, levels, "rhs_evaluations"),
                       ratio_rows(rows, levels, wall_key)):
        def cell(b):
            return "none" if b is None else f"{b['method']} {'≤ ' if b['how'] == UPPER_BOUND else ''}{b['cost']:.3g}"
        print(f"| {r['level']:.0e} | {cell(r['ours'])} | {cell(r['scipy'])} | {e['ratio']:.3g} | "
              f"{r['ratio']:.3g} | {w['ratio']:.3g} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
