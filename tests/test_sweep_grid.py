"""``softbody sweep``'s grid: --vary parsing (lists, linear, log, vectors, shorthands), validation, bad input."""
from __future__ import annotations

import math

import pytest

from softbody_app.cli.main import main
from softbody_app.core import SceneError, load_preset
from softbody_app.sweep.grid import build_points, grid_size, parse_vary


def test_comma_list_and_linear_range():
    p = parse_vary("contact.friction=0:1:11")
    assert p.keys == ("contact.friction",)
    assert p.values == tuple(i / 10 for i in range(11))  # 0.3, not 0.30000000000000004
    assert parse_vary("solver.dt=0.0005, 0.001,0.002").values == (0.0005, 0.001, 0.002)
    assert parse_vary("dt=0.004:0.001:4").values == (0.004, 0.003, 0.002, 0.001)  # descending too
    assert parse_vary("dt=0.002:0.002:1").values == (0.002,)


def test_log_range_is_geometric_with_exact_ends():
    values = parse_vary("springs.structural.stiffness=1e3:1e5:log:9").values
    assert len(values) == 9 and values[0] == 1e3 and values[-1] == 1e5
    ratios = [b / a for a, b in zip(values, values[1:])]
    assert all(math.isclose(r, 10 ** 0.25, rel_tol=1e-10) for r in ratios)
    assert values[4] == 1e4  # the middle of a decade pair is exactly a power of ten


def test_integer_vector_bool_choice_and_terrain_values():
    assert parse_vary("body.n=3:9:4").values == (3, 5, 7, 9)
    assert all(isinstance(v, int) for v in parse_vary("n=3,4").values)
    assert parse_vary("body.center=0,9,0; 0,12,1").values == ((0.0, 9.0, 0.0), (0.0, 12.0, 1.0))
    assert parse_vary("solver.linearized=true,false").values == (True, False)
    assert parse_vary("integrator=rk4,implicit-euler").keys == ("solver.integrator",)
    assert parse_vary("terrain=plane,none,sphere+bowl").values == ("plane", "none", "sphere+bowl")


def test_shorthands_map_to_scene_keys_and_the_grid_is_the_product_in_order():
    params = [parse_vary("spring-k=1000,3000"), parse_vary("dt=0.001,0.002,0.003"),
              parse_vary("terrain=none,sphere+plane")]
    assert params[0].keys == tuple(f"springs.{t}.stiffness" for t in ("structural", "shear", "bending"))
    points = build_points(load_preset("plane"), params)
    assert grid_size(params) == len(points) == 12
    p = points[7]  # row-major: index = (i * 3 + j) * 2 + k
    assert p.index == 7 and p.values == {"spring-k": 3000.0, "dt": 0.001, "terrain": "sphere+plane"}
    s = p.scene
    assert s.springs.structural.stiffness == s.springs.shear.stiffness == s.springs.bending.stiffness == 3000.0
    assert s.springs.structural.damping == 60.0  # the rest of the scene is the preset's
    assert s.solver.dt == 0.001 and [c.type for c in s.colliders] == ["sphere", "plane"]
    assert points[0].scene.colliders == ()


def test_collider_field_keys():
    points = build_points(load_preset("sphere"), [parse_vary("colliders[0].radius=2,3.5")])
    assert [p.scene.colliders[0].radius for p in points] == [2.0, 3.5]
    with pytest.raises(SceneError, match=r"colliders\[5\].radius: the scene has 2 colliders"):
        build_points(load_preset("sphere"), [parse_vary("colliders[5].radius=2")])


@pytest.mark.parametrize("text, message", [
    ("dt", r"--vary: must be KEY=VALUES \(got 'dt'\)"),
    ("solver.dtt=0.001", r"unknown scene key 'solver.dtt' \(did you mean solver.dt\?"),
    ("dt=fast", r"must be a comma list of numbers, start:stop:count or start:stop:log:count \(got 'fast'\)"),
    ("dt=0.001:0.002", r"must be a comma list of numbers"),
    ("dt=1:2:lin:3", r"a range is start:stop:count or start:stop:log:count"),
    ("dt=0:0.01:log:3", r"a log range needs start and stop > 0"),
    ("dt=0.001:0.002:0", r"a count >= 1"),
    ("dt=", r"no values"),
    ("n=3:10:4", r"n takes integers \(got 3, 5.33333"),
    ("body.center=0,9", r"a ';' list of X,Y,Z vectors"),
    ("terrain=plane,moon", r"terrain takes none or terrain names"),
    ("linearized=yes", r"takes true or false"),
])
def test_bad_vary_text_is_one_line_naming_it(text, message):
    with pytest.raises(SceneError, match=message) as info:
        parse_vary(text)
    assert "\n" not in str(info.value) and str(info.value).startswith("--vary")


@pytest.mark.parametrize("texts, message", [
    (["dt=0.001,-1"], r"--vary dt=0.001,-1: solver.dt: must be a number > 0 s \(got -1\)"),
    (["integrator=rk4,rk5"], r"solver.integrator: must be one of .* \(got 'rk5'\)"),
    (["friction=0,2", "friction=1"], r"--vary friction: given twice"),
    (["spring-k=1e3", "springs.shear.stiffness=1e4"], r"springs.shear.stiffness is set by two --vary"),
    (["restitution=0:1.5:4"], r"contact.restitution: must be a number in \[0, 1\] \(got 1.5\)"),
])
def test_every_point_is_validated_before_anything_runs(texts, message):
    with pytest.raises(SceneError, match=message):
        build_points(load_preset("plane"), [parse_vary(t) for t in texts])


def test_cli_bad_key_or_value_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys):
    for vary, needle in (("solver.dtt=0.001", "unknown scene key 'solver.dtt'"),
                         ("dt=0.001,0", "solver.dt: must be a number > 0 s (got 0)")):
        out = tmp_path / "out"
        code = main(["sweep", "--n", "3", "--vary", vary, "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2 and needle in err and err.count("\n") == 1, err
        assert err.startswith("softbody sweep: --vary")
        assert not out.exists()
    assert main(["sweep", "--n", "3", "--out", str(tmp_path / "x")]) == 2
    assert "--vary: give at least one" in capsys.readouterr().err
    assert main(["sweep", "--vary", "dt=0.001", "--out", str(tmp_path / "y"), "--scheduler", "tcp://h:1"]) == 2
    assert "--scheduler: needs --executor dask" in capsys.readouterr().err
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "sweep.toml").write_text("")
    assert main(["sweep", "--vary", "dt=0.001", "--out", str(tmp_path / "full")]) == 2
    assert "is not empty" in capsys.readouterr().err
    assert main(["sweep", "--resume", str(tmp_path / "y")]) == 2
    assert "holds no sweep.toml" in capsys.readouterr().err
    assert main(["sweep", "--resume", str(tmp_path / "full"), "--n", "4"]) == 2
    assert "--resume: takes the scene and grid from its sweep.toml, not --n" in capsys.readouterr().err
    assert main(["sweep", "--vary", "dt=0.001", "--out", str(tmp_path / "z"), "--workers", "0"]) == 2
    assert "--workers: must be an integer >= 1 (got 0)" in capsys.readouterr().err


def test_the_core_stays_free_of_the_sweep_and_its_executors():
    from test_core_imports import loaded_modules

    modules = loaded_modules(
        "from softbody_app.core import Simulation, load_preset\n"
        "Simulation.from_scene(load_preset('plane').with_values({'body.n': 3})).step(2)\n")
    assert not [m for m in modules if m.startswith("softbody_app.sweep") or m.split(".")[0] in
                ("dask", "distributed", "pyarrow")]
    # and the command line's parser pays for neither Dask nor pyarrow
    modules = loaded_modules("from softbody_app.cli.main import build_parser\nbuild_parser()\n")
    assert "softbody_app.cli.sweep_command" in modules
    assert not [m for m in modules if m.split(".")[0] in ("dask", "distributed", "pyarrow")]


def test_without_pyarrow_the_table_is_csv_alone(tmp_path, monkeypatch):
    import sys

    from softbody_app.sweep.runner import write_outputs

    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow now raises ImportError
    params = [parse_vary("dt=0.001,0.002"), parse_vary("friction=0,1"), parse_vary("n=3,4")]
    records = {0: {"index": 0, "dt": 0.001, "friction": 0.0, "n": 3, "status": "ok", "steps": 10}}
    files = write_outputs(tmp_path, params, records, "steps")
    assert [f.name for f in files] == ["runs.csv"] and not (tmp_path / "runs.parquet").exists()
    header, row = (tmp_path / "runs.csv").read_text().splitlines()
    assert header.startswith("index,dt,friction,n,status,") and row.startswith("0,0.001,0.0,3,ok,")


def test_progress_counts_points_failures_and_time_left():
    import io

    from softbody_app.sweep.progress import SweepProgress

    now = [100.0]
    stream = io.StringIO()
    bar = SweepProgress(10, already=4, stream=stream, clock=lambda: now[0])  # 4 done before a resume
    now[0] = 130.0
    bar.record({"status": "diverged"})   # 1 point run in 30 s, 5 left
    now[0] = 160.0
    bar.record({"status": "error"})      # 2 in 60 s, 4 left
    lines = stream.getvalue().splitlines()
    assert lines[0].endswith("] 5/10 points, 1 diverged, 0 failed, 30 s elapsed, about 2.5 min left")
    assert lines[1].endswith("] 6/10 points, 1 diverged, 1 failed, 60 s elapsed, about 2.0 min left")
