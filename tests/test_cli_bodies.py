"""``softbody simulate`` on a scene of several bodies: the npz and the JSON give each
particle's body, the JSON each body's energies (which add up to the totals), and the
human summary names the bodies."""
from __future__ import annotations

import json

import numpy as np
import pytest

from cli_helpers import cli
from softbody_app.core import Simulation, load_preset, save_scene


@pytest.fixture
def two_cubes(tmp_path):
    """The two-cubes preset with 3^3 and 4^3 particles, as a scene file."""
    scene = load_preset("two-cubes").with_values({"bodies.0.n": 3, "bodies.1.n": 4,
                                                  "solver.duration": 0.05})
    path = tmp_path / "two.toml"
    save_scene(scene, path)
    return scene, path


def test_npz_and_json_give_each_particles_body(two_cubes, tmp_path, capsys):
    scene, path = two_cubes
    out_file = tmp_path / "run.npz"
    code, out, err = cli(["simulate", "--scene", str(path), "--output", str(out_file), "--json"], capsys)
    assert code == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    data = np.load(out_file)
    expected = np.repeat([0, 1], [27, 64])
    np.testing.assert_array_equal(data["body"], expected)
    assert data["x"].shape[1] == 91 and data["body"].dtype == np.int32
    assert summary["body"] == expected.tolist()
    # the totals keep their four keys; each body has its own, and they add up to the totals
    assert set(summary["energy"]) == {"kinetic", "spring", "gravity", "total"}
    rows = summary["bodies"]
    assert [(r["name"], r["shape"], r["start"], r["stop"], r["particles"]) for r in rows] == [
        ("lower", "cube", 0, 27, 27), ("upper", "cube", 27, 91, 64)]
    for key in ("kinetic", "spring", "gravity", "total"):
        assert sum(r["energy"][key] for r in rows) == pytest.approx(summary["energy"][key], rel=1e-9, abs=1e-9)
    # each body's energy is that body's alone: the same run in the library, summed by hand
    sim = Simulation.from_scene(load_preset("two-cubes").with_values(
        {"bodies.0.n": 3, "bodies.1.n": 4}))
    sim.step(summary["steps"])
    m, x, v = sim.model.mass, sim.state.x, sim.state.v
    for b, row in enumerate(rows):
        mine = sim.model.body == b
        kinetic = 0.5 * np.sum(m[mine, None] * v[mine] ** 2)
        gravity = -np.sum(m[mine, None] * x[mine] * sim.model.gravity)
        assert row["energy"]["kinetic"] == pytest.approx(kinetic, rel=1e-9)
        assert row["energy"]["gravity"] == pytest.approx(gravity, rel=1e-9)
        assert row["mass"] == pytest.approx(m[mine].sum())


def test_human_summary_names_the_bodies(two_cubes, capsys):
    _scene, path = two_cubes
    code, out, err = cli(["simulate", "--scene", str(path)], capsys)
    assert code == 0, err
    lines = out.splitlines()
    assert any("'lower' (cube): 27 particles" in line for line in lines)
    assert any("'upper' (cube): 64 particles" in line for line in lines)


def test_one_body_scene_reports_one_body(capsys):
    code, out, err = cli(["simulate", "--preset", "plane", "--n", "3", "--duration", "0.01", "--json"], capsys)
    assert code == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["body"] == [0] * 27
    assert len(summary["bodies"]) == 1 and summary["bodies"][0]["particles"] == 27
    assert summary["bodies"][0]["energy"]["total"] == pytest.approx(summary["energy"]["total"], rel=1e-12)
