"""The bench on a tiny body: its measured orders and limits must agree with theory.

One tiny run (n = 3, runs of 0.5-2 s) is shared by the tests in this module.
"""
from __future__ import annotations

import numpy as np
import pytest

from softbody_app.bench.config import TINY
from softbody_app.bench.runner import run_bench
from softbody_app.bench.timing import available_adaptive, available_integrators

HAS_IMPLICIT = "implicit-euler" in available_integrators(("implicit-euler",))
ADAPTIVE = available_adaptive(TINY.adaptive_integrators)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    results = run_bench(TINY, out, cache_dir=out / "cache", show_progress=False, pin=False)
    return out, results


def test_report_files_are_written(tiny):
    out, _ = tiny
    for name in ("report.md", "stability.md", "work_precision.csv", "contact_precision.csv",
                 "stability_presets.csv", "stability_hard_cases.csv", "scaling.csv"):
        assert (out / name).stat().st_size > 0, name
    for name in ("work_precision.png", "contact_precision.png", "stability_heatmap.png", "scaling.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    text = (out / "report.md").read_text()
    for heading in ("## Machine", "## Work-precision", "## Stability", "## Scaling", "numpy", "scipy"):
        assert heading in text


def test_smooth_case_orders_match_the_classical_orders(tiny):
    orders = tiny[1]["work_precision"]["orders"]
    assert 0.8 <= orders["explicit-euler"] <= 1.3
    assert 1.7 <= orders["midpoint"] <= 2.3
    assert 3.3 <= orders["rk4"] <= 4.7
    if HAS_IMPLICIT:
        assert 0.8 <= orders["implicit-euler"] <= 1.3


def test_errors_shrink_as_dt_halves_and_scipy_meets_its_tolerance(tiny):
    rows = tiny[1]["work_precision"]["rows"]
    rk4 = sorted((r["parameter"], r["error"]) for r in rows if r["method"] == "rk4")
    errors = [e for _dt, e in rk4]
    assert all(a < b for a, b in zip(errors, errors[1:]))  # smaller dt, smaller error
    dop = [r for r in rows if r["method"] == "DOP853" and r["status"] == "ok"]
    assert dop and all(r["error"] < 100 * r["parameter"] for r in dop)


@pytest.mark.skipif(not ADAPTIVE, reason="no adaptive integrator in the core yet")
def test_adaptive_runs_reach_their_requested_tolerance(tiny):
    """Each adaptive run's error (against the DOP853 reference) at most 10 x its rtol (atol =
    rtol x edge), falling as rtol falls, for more accepted steps; dopri5's also at least
    rtol / 10.  (dop853's error estimate is pessimistic at loose rtol: there it lands 10-200x
    below the request, docs/benchmarks.md.)"""
    rows = tiny[1]["work_precision"]["rows"]
    edge = tiny[1]["work_precision"]["scene"].body.size
    for name in ADAPTIVE:
        mine = sorted((r for r in rows if r["method"] == name), key=lambda r: -r["parameter"])
        assert [r["parameter"] for r in mine] == list(TINY.wp_adaptive_tolerances)
        for r in mine:
            assert r["status"] == "ok" and r["adaptive"], r
            assert r["error"] <= 10 * r["parameter"], r
            if name == "dopri5":
                assert r["error"] >= 0.1 * r["parameter"], r
            assert r["atol"] == pytest.approx(r["parameter"] * edge)
            assert isinstance(r["rejected_steps"], int)
        errors = [r["error"] for r in mine]
        assert all(a > b for a, b in zip(errors, errors[1:]))
        assert mine[-1]["steps"] > mine[0]["steps"]


def test_report_prints_the_ratio_to_scipy_at_every_error_level(tiny):
    """One row per decade 1e-2 to 1e-8 in each table: first the load-free ratio of rhs
    evaluations, then our cheapest interpolated CPU cost over SciPy's and the same in wall
    time, as the CSV's curves give them."""
    from softbody_app.bench.cost_curves import ratio_rows

    out, results = tiny
    text = (out / "report.md").read_text()
    rows = results["work_precision"]["rows"]
    assert all(r["cpu_s"] is None or r["cpu_s"] > 0 for r in rows)
    levels = [10.0 ** -k for k in range(2, 9)]
    evaluations_first = text.index("Right-hand-side evaluations to reach") < text.index("CPU time to reach")
    assert evaluations_first
    for r, count, wall in zip(ratio_rows(rows, levels), ratio_rows(rows, levels, "rhs_evaluations"),
                              ratio_rows(rows, levels, "wall_cost_s_per_s")):
        lines = [x for x in text.splitlines() if x.startswith(f"| {r['level']:.0e} |")]
        counts, costs = ([c.strip() for c in x.strip().strip("|").split("|")] for x in lines[:2])
        for cell, ratio in ((counts[3], count["ratio"]), (costs[4], r["ratio"]), (costs[5], wall["ratio"])):
            assert cell.split(" ")[0] == (f"{ratio:.3g}" if np.isfinite(ratio) else "—"), lines
    if ADAPTIVE:
        assert "achieved error against the requested tolerance" in text


@pytest.mark.skipif(not ADAPTIVE, reason="no adaptive integrator in the core yet")
def test_contact_adaptive_runs_are_compared_with_the_fixed_step_ones(tiny):
    out, results = tiny
    ct = results["contact"]
    adaptive = [r for r in ct["rows"] if r.get("adaptive")]
    assert {(r["method"], r["rtol"]) for r in adaptive} == {
        (m, t) for m in ADAPTIVE for t in TINY.contact_adaptive_tolerances}
    for r in adaptive:
        assert r["status"] == "ok" and 0 < r["error"] < 0.05, r   # the drop lands and is tracked
        assert r["dt"] == pytest.approx(TINY.contact_duration / r["steps"])
    assert "Adaptive runs of the same drop" in (out / "report.md").read_text()


def test_rk4_stable_dt_is_larger_than_explicit_eulers(tiny):
    rows = {r["integrator"]: r for r in tiny[1]["stability"]["presets"] if r["preset"] == "plane"}
    assert rows["rk4"]["measured"] > 1.2 * rows["explicit-euler"]["measured"]


def test_damped_limits_agree_with_the_fastest_mode_prediction(tiny):
    # with D = 60 the top mode is real and negative: the linear limit is the real one
    for r in tiny[1]["stability"]["hard"]:
        if r["damping"] == 60.0 and r["integrator"] != "implicit-euler":
            assert 0.8 <= r["measured"] / r["predicted"] <= 1.25, r


def test_rk4_limit_over_euler_limit_is_the_stability_interval_ratio(tiny):
    # real negative eigenvalue: RK4 is stable to h|lambda| = 2.785, Euler to 2
    hard = tiny[1]["stability"]["hard"]
    for k in TINY.hard_stiffness:
        cell = {r["integrator"]: r for r in hard if r["stiffness"] == k and r["damping"] == 60.0}
        lam = complex(cell["rk4"]["eigenvalue_re"], cell["rk4"]["eigenvalue_im"])
        if abs(lam.imag) < 1e-6 * abs(lam.real):
            ratio = cell["rk4"]["measured"] / cell["explicit-euler"]["measured"]
            assert ratio == pytest.approx(2.785 / 2.0, rel=0.15)


@pytest.mark.skipif(not HAS_IMPLICIT, reason="implicit Euler not in the core yet")
def test_implicit_euler_is_stable_at_every_dt_tried(tiny):
    st = tiny[1]["stability"]
    implicit = [r for r in st["presets"] + st["hard"] if r["integrator"] == "implicit-euler"]
    assert implicit and st["implicit_ok"]
    for r in implicit:
        assert set(r["ladder"]) == set(TINY.implicit_ladder)
        assert all(why == "" for why in r["ladder"].values()), r["failure"]


@pytest.mark.skipif(not HAS_IMPLICIT, reason="implicit Euler not in the core yet")
def test_implicit_euler_loses_more_energy_at_larger_dt(tiny):
    curves = tiny[1]["stability"]["damping"]
    implicit = sorted((c["dt"], c["energy"][-1] / c["energy"][0]) for c in curves
                      if c["integrator"] == "implicit-euler")
    kept = [k for _dt, k in implicit]
    assert all(k < 1.0 for k in kept)
    assert all(a > b for a, b in zip(kept, kept[1:]))  # larger dt keeps less
    rk4 = next(c for c in curves if c["integrator"] == "rk4")
    assert rk4["energy"][-1] / rk4["energy"][0] == pytest.approx(1.0, abs=1e-3)


def test_contact_errors_shrink_with_dt_towards_the_reference(tiny):
    # the tilted drop against RK4 at 1/8 ms: every explicit method's error falls with dt (the
    # contact band of old held midpoint's and RK4's at ~1 % of the edge whatever the dt)
    ct = tiny[1]["contact"]
    finest = min(r["error"] for r in ct["rows"] if not r.get("adaptive"))
    assert ct["reference"]["check_error"] < 0.5 * finest         # midpoint at 2x the reference dt: 2e-4
    for name in ("explicit-euler", "midpoint", "rk4"):
        errors = [r["error"] for r in sorted(ct["rows"], key=lambda r: -r["dt"]) if r["method"] == name]
        assert min(errors) > 1e-7, (name, errors)                # these runs hit the plane: not exact
        assert errors[-1] < 0.5 * errors[0], (name, errors)
        assert ct["orders"][name] > 0.5, (name, ct["orders"][name])
    text = (tiny[0] / "report.md").read_text()
    assert "## Contact work-precision" in text


def test_scaling_cost_grows_with_body_size(tiny):
    rows = tiny[1]["scaling"]["rows"]
    for name in {r["integrator"] for r in rows}:
        mine = sorted((r["particles"], r["peak_memory_mb"]) for r in rows if r["integrator"] == name)
        assert mine[-1][1] > mine[0][1]  # 64 particles need more memory than 27


def test_scaling_times_the_two_cube_scene_beside_one_cube(tiny):
    """The scaling section's several-body row: two cubes of the tiny n, flat at rest, one on
    the other above the plane, timed for every integrator the cube rows were, with the ratio
    to the one-cube row of the same n."""
    from softbody_app.bench.scaling_scenes import two_cubes_scene

    out, results = tiny
    rows = [r for r in results["scaling"]["scenes"] if r["scene"].startswith("two-cubes")]
    cubes = results["scaling"]["rows"]
    assert {r["integrator"] for r in rows} == {r["integrator"] for r in cubes}
    n = TINY.scaling_bodies_n
    for r in rows:
        one = next(c for c in cubes if c["n"] == n and c["integrator"] == r["integrator"])
        assert r["bodies"] == 2 and r["particles"] == 2 * one["particles"] and r["springs"] == 2 * one["springs"]
        assert r["ratio_to_one_cube"] == pytest.approx(r["ms_per_step"] / one["ms_per_step"])
    # the scene as timed: both cubes flat and at rest, 5 mm gaps, the upper centred on the lower
    scene = two_cubes_scene(n)
    lower, upper = scene.bodies
    assert lower.center[1] - lower.size / 2 == pytest.approx(-1.0 + 0.005)
    assert (upper.center[1] - upper.size / 2) - (lower.center[1] + lower.size / 2) == pytest.approx(0.005)
    assert lower.rotation == upper.rotation == 0.0 and upper.velocity == (0.0, 0.0, 0.0)
    assert (out / "scaling_scenes.csv").stat().st_size > 0
    assert "### Several bodies" in (out / "report.md").read_text()
