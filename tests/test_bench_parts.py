"""Bench building blocks on exact data: Jacobian, order and exponent fits, cache, CLI errors."""
from __future__ import annotations

import numpy as np
import pytest

from softbody_app.bench.cost_curves import NOT_REACHED, UPPER_BOUND, cost_at_error, ratio_rows
from softbody_app.bench.ode_system import FlatSystem
from softbody_app.bench.reference import position_error, reference_final_state
from softbody_app.bench.report import cheapest
from softbody_app.bench.scaling import fit_exponent
from softbody_app.bench.work_precision import observed_order
from softbody_app.cli.main import main
from softbody_app.core import build_model, load_preset


def test_analytic_jacobian_matches_central_differences():
    model = build_model(load_preset("plane").with_values({"body.n": 3}))
    system = FlatSystem(model)
    rng = np.random.default_rng(3)
    y = system.initial_y() + 0.05 * rng.standard_normal(6 * model.num_particles)
    J = system.jacobian(0.0, y).toarray()
    eps = 1e-6
    numeric = np.empty_like(J)
    for j in range(y.size):
        e = np.zeros_like(y)
        e[j] = eps
        numeric[:, j] = (system.rhs(0.0, y + e) - system.rhs(0.0, y - e)) / (2 * eps)
    assert np.abs(J - numeric).max() < 1e-6 * np.abs(J).max()
    pattern = system.sparsity().toarray()
    assert not ((np.abs(numeric) > 1e-9) & (pattern == 0)).any()  # the pattern covers J


def test_observed_order_recovers_a_power_law_and_ignores_the_floor():
    dts = [0.01, 0.005, 0.0025, 0.00125, 0.000625]
    errors = [3.0 * d ** 4 for d in dts]
    errors[-1] = 1e-13  # at the reference's accuracy: must be left out
    assert observed_order(dts, errors) == pytest.approx(4.0, abs=1e-9)


def test_fit_exponent_recovers_a_power_law():
    particles = [125, 512, 1000, 3375, 8000]
    ms = [0.002 * p ** 1.3 for p in particles]
    assert fit_exponent(particles, ms) == pytest.approx(1.3, abs=1e-9)


def test_cheapest_run_below_an_error_level():
    rows = [{"method": "a", "family": "ours", "cost_s_per_s": 1.0, "error": 1e-3, "status": "ok"},
            {"method": "b", "family": "scipy", "cost_s_per_s": 0.5, "error": 1e-2, "status": "ok"},
            {"method": "c", "family": "scipy", "cost_s_per_s": 0.1, "error": 1e-5, "status": "diverged"}]
    assert cheapest(rows, 1e-2)["method"] == "b"
    assert cheapest(rows, 1e-3)["method"] == "a"
    assert cheapest(rows, 1e-4) is None


def _power_law_rows(method, family, scale, order, costs):
    """Runs on the curve error = scale * cost^-order (exact in log-log)."""
    return [{"method": method, "family": family, "cost_s_per_s": c, "error": scale * c ** -order,
             "status": "ok"} for c in costs]


def test_ratio_table_reads_costs_off_power_law_curves():
    rows = (_power_law_rows("a", "ours", 1e-2, 4, [1, 2, 4, 8, 16, 32])
            + _power_law_rows("b", "ours", 1e-3, 1, [0.5, 1, 2, 4])
            + _power_law_rows("S", "scipy", 1e-1, 3, [1, 2, 4, 8, 16]))
    rows.reverse()  # the sweep order must not matter
    # a diverged run, far cheaper and "exact", must not count
    rows.append({"method": "S", "family": "scipy", "cost_s_per_s": 0.01, "error": 1e-12,
                 "status": "diverged"})
    table = {r["level"]: r for r in ratio_rows(rows, (1e-2, 1e-3, 1e-4, 1e-5, 1e-9))}
    # 1e-2: b's cheapest run (2e-3) already meets it: its cost is an upper bound
    assert table[1e-2]["ours"] == {"method": "b", "cost": 0.5, "how": UPPER_BOUND}
    assert table[1e-2]["scipy"]["cost"] == pytest.approx(10 ** (1 / 3), rel=1e-12)
    # 1e-3: b is exactly on a run; a's curve would cost 10^(1/4), more
    assert table[1e-3]["ours"]["method"] == "b"
    assert table[1e-3]["ours"]["cost"] == pytest.approx(1.0, rel=1e-12)
    assert table[1e-3]["ratio"] == pytest.approx(1.0 / 100 ** (1 / 3), rel=1e-12)
    # 1e-4: beyond b's finest run; a between its runs at costs 2 and 4, S between 8 and 16
    assert table[1e-4]["ours"]["method"] == "a" and table[1e-4]["ours"]["how"] == "interpolated"
    assert table[1e-4]["ours"]["cost"] == pytest.approx(10 ** 0.5, rel=1e-12)
    assert table[1e-4]["scipy"]["cost"] == pytest.approx(10.0, rel=1e-12)
    assert table[1e-4]["ratio"] == pytest.approx(10 ** -0.5, rel=1e-12)
    # 1e-5: SciPy's finest run (2.4e-5) does not reach it: no extrapolation, no ratio
    assert table[1e-5]["ours"]["cost"] == pytest.approx(1000 ** 0.25, rel=1e-12)
    assert table[1e-5]["scipy"] is None and np.isnan(table[1e-5]["ratio"])
    assert table[1e-9]["ours"] is None and table[1e-9]["scipy"] is None


def test_cost_at_error_takes_the_first_crossing_by_cost():
    # a noisy curve: the run at cost 3 is worse than the one at cost 2; the level 1e-3 is
    # first met at cost 2, between (1, 1e-2) and (2, 1e-4): log-log midpoint
    points = [(3.0, 5e-3), (1.0, 1e-2), (2.0, 1e-4), (4.0, 1e-6)]
    cost, how = cost_at_error(points, 1e-3)
    assert how == "interpolated" and cost == pytest.approx(2 ** 0.5, rel=1e-12)
    assert cost_at_error(points, 1e-7) == (pytest.approx(float("nan"), nan_ok=True), NOT_REACHED)
    assert cost_at_error([(1.0, float("nan")), (2.0, 0.0)], 1e-3)[1] == NOT_REACHED


def test_reference_is_cached_with_its_parameters(tmp_path):
    scene = load_preset("free").with_values({"body.n": 2})
    x1, _v1, info1 = reference_final_state(scene, 0.1, tmp_path)
    x2, _v2, info2 = reference_final_state(scene, 0.1, tmp_path)
    assert not info1["cached"] and info2["cached"] and info1["file"] == info2["file"]
    np.testing.assert_array_equal(x1, x2)
    other = scene.with_values({"springs.structural.stiffness": 4000.0})
    _x3, _v3, info3 = reference_final_state(other, 0.1, tmp_path)
    assert not info3["cached"] and info3["file"] != info1["file"]
    # a spinning body moved: the reference is not just the initial state
    assert position_error(build_model(scene).rest_positions, x1, scene.body.size) > 1e-3


@pytest.mark.parametrize("argv, flag", [(["bench", "--only", "speed"], "--only"),
                                        (["bench", "--out", "/nonexistent/dir/x"], "--out")])
def test_bad_flags_exit_2_with_one_line(argv, flag, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("softbody bench: " + flag) and "\n" not in err


def test_first_contact_time_matches_a_simulated_drop():
    from softbody_app.bench.stability import first_contact_time
    from softbody_app.core import Simulation

    model = build_model(load_preset("plane").with_values({"body.n": 3}))
    predicted = first_contact_time(model)
    sim = Simulation(model, "rk4", 0.001)
    plane = model.colliders[0]
    while plane.signed_distance(sim.state.x).min() > model.contact.tolerance and sim.time < 3.0:
        sim.step(1)
    # a body at rest in its lattice falls rigidly: the gap closes as g t^2 / 2
    assert 1.0 < predicted < 3.0
    assert sim.time == pytest.approx(predicted, abs=0.002)


def test_each_contact_step_solves_again_to_itself_from_its_final_contact_set():
    """The contact set a step ends with is the one its returned positions solve: repeated
    from the same state with that set given (no search), the step lands on the same
    positions, with fewer Newton iterations. A step returned from before its last change
    of the set (a cone correction not solved again, say) lands elsewhere."""
    from softbody_app.bench.contact_search import LANDING, contact_search_cost

    preset, values, duration = LANDING
    row = contact_search_cost(preset, {**values, "body.n": 6, "solver.dt": 1 / 60}, duration)
    assert row["compared"] >= 30 and row["elsewhere"] == 0
    assert row["newton_given"] < row["newton_searched"]


def _lowest_elastic_frequency(model):
    """rad/s: the smallest non-rigid omega of K v = omega^2 M v at the rest pose."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import eigsh

    from softbody_app.core.stability import rest_matrices

    stiffness = rest_matrices(model)[0].tocsc()
    mass = sp.diags(np.repeat(model.mass, 3)).tocsc()
    omega2 = np.sort(eigsh(stiffness, k=8, M=mass, sigma=-1.0, which="LM")[0])
    assert np.all(np.abs(omega2[:6]) < 1e-6 * omega2[6])  # six rigid modes
    return float(np.sqrt(omega2[6]))


def test_same_jelly_scaling_case_keeps_the_cubes_mass_and_material():
    """The bench's finer-lattice landing is the same body: its mass and its slowest elastic
    vibration (set by the material's wave speed over the edge) stay put as n grows, where
    the default constants' cube gets heavier and softer (omega ~ 1 / n)."""
    from softbody_app.bench.perf import SCALING_CASES, _case_values

    def model(case, n):
        preset, values, _ = SCALING_CASES[case]
        return build_model(load_preset(preset).with_values({**_case_values(values, n), "body.n": n}))

    coarse, fine = model("landing (same jelly)", 6), model("landing (same jelly)", 10)
    assert fine.mass.sum() == pytest.approx(coarse.mass.sum()) == pytest.approx(1000.0)
    same = _lowest_elastic_frequency(fine) / _lowest_elastic_frequency(coarse)
    assert same == pytest.approx(1.0, abs=0.07)  # discretisation error only (1.054)
    # the default constants' wave speed is spacing x (K / m)^1/2, so omega falls about as the
    # spacing, 5 / 9 (0.66 with the same discretisation error)
    default = _lowest_elastic_frequency(model("landing", 10)) / _lowest_elastic_frequency(model("landing", 6))
    assert default < 0.75


def test_an_adaptive_contact_run_below_every_fixed_error_is_set_against_the_finest():
    from softbody_app.bench.report import contact_adaptive_table

    # midpoint at first order: error = 0.5 dt, cost = 1e-3 / dt (s per s)
    rows = [{"method": "midpoint", "dt": dt, "error": 0.5 * dt, "cost_s_per_s": 1e-3 / dt,
             "status": "ok"} for dt in (2e-3, 1e-3, 5e-4)]
    base = {"method": "dopri5", "status": "ok", "adaptive": True, "steps": 10, "rejected_steps": 1,
            "dt": 1e-3}
    rows += [dict(base, rtol=1e-4, error=4e-4, cost_s_per_s=0.5),    # on the curve: 1.25 there
             dict(base, rtol=1e-5, error=1e-4, cost_s_per_s=1.0),    # below it, cheaper than the finest (2)
             dict(base, rtol=1e-6, error=5e-5, cost_s_per_s=3.0)]    # below it, dearer
    lines = {line.split("|")[2].strip(): line for line in contact_adaptive_table(rows)[2:]}
    assert "| 0.4 | yes |" in lines["1e-04"]
    assert "finest: midpoint dt 0.0005 s" in lines["1e-05"] and "| 0.5 | yes, and more accurate" in lines["1e-05"]
    assert lines["1e-06"].rstrip().endswith("| 1.5 | — |")
