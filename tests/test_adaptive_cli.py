"""``softbody simulate`` with an adaptive integrator: the saved frames land on their times,
``--json`` reports the accepted and rejected steps, and a stability-limited run says so once."""
from __future__ import annotations

import json

import numpy as np
import pytest

from cli_helpers import cli
from softbody_app.core import Simulation, load_preset


def test_saved_frames_land_on_their_times_and_match_a_direct_run(tmp_path, capsys):
    path = tmp_path / "run.npz"
    code, out, err = cli(["simulate", "--preset", "plane", "--n", "3", "--integrator", "dopri5",
                          "--dt", "0.01", "--duration", "1.5", "--rtol", "1e-5", "--save-every", "7",
                          "--output", str(path), "--json"], capsys)
    assert code == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    data = np.load(path)
    # every 7th step of dt = 10 ms, whatever steps the controller took in between, and the last
    assert np.allclose(data["t"][:-1], 0.07 * np.arange(len(data["t"]) - 1), rtol=0, atol=1e-12)
    assert data["t"][-2:] == pytest.approx([1.47, 1.5], abs=1e-12)
    assert summary["steps"] == 150 and summary["sim_seconds"] == pytest.approx(1.5, abs=1e-12)
    assert summary["accepted_steps"] >= 150 and summary["rejected_steps"] > 0  # it lands at ~1.2 s
    assert summary["force_evaluations"] >= 6 * summary["accepted_steps"]
    assert summary["rtol"] == 1e-5 and summary["atol"] == [1e-5, 1e-5]
    # the same frames as the core's own run to those times
    sim = Simulation.from_scene(load_preset("plane").with_values(
        {"body.n": 3, "solver.integrator": "dopri5", "solver.dt": 0.01, "solver.rtol": 1e-5}))
    sim.advance(0.7)
    assert np.array_equal(sim.state.x, data["x"][10])


def test_json_reports_a_stability_limited_run_once(capsys):
    # the reference plane's dampers make it stiff for an explicit method (lambda ~ -976 1/s):
    # at a loose tolerance the steps sit at dopri5's stability limit, not at what 1e-2 allows
    argv = ["simulate", "--preset", "plane", "--n", "4", "--integrator", "dopri5", "--dt", "0.05",
            "--duration", "1", "--rtol", "1e-2"]
    code, out, err = cli(argv + ["--json"], capsys)
    assert code == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    warning = summary["stiffness_warning"]
    assert "limited by stability" in warning and "implicit-euler" in warning
    assert summary["last_dt"] < 0.2 * 0.05
    code, out, err = cli(argv, capsys)
    assert code == 0 and err.count("limited by stability") == 1, err
    # a free, undamped cube at the same tolerance is limited by the tolerance: no warning
    code, out, err = cli(["simulate", "--preset", "free", "--n", "4", "--integrator", "dopri5", "--dt", "0.05",
                          "--duration", "1", "--rtol", "1e-2", "--json"], capsys)
    assert code == 0 and json.loads(out.strip().splitlines()[-1])["stiffness_warning"] is None
