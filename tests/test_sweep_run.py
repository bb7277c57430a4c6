"""``softbody sweep`` runs: the same table from every executor, divergence rows, failing points,
resume after Ctrl-C, and the outputs (CSV, Parquet, sweep.toml, heat map and line plot).

Tiny bodies (n = 3) and short runs; the executors' start-up (spawned workers, a Dask
LocalCluster) is most of the time.
"""
from __future__ import annotations

import csv
import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from softbody_app.cli.main import main
from softbody_app.core import Simulation, SimulationDiverged, load_preset
from softbody_app.sweep.columns import TIMING_COLUMNS
from softbody_app.sweep.executors import dask_available, start_method
from softbody_app.sweep.grid import build_points, parse_vary
from softbody_app.sweep.point import run_point
from softbody_app.sweep.runner import Sweep, run_sweep
from softbody_app.sweep.table import read_journal

ROOT = Path(__file__).resolve().parents[1]
# flat, 0.3 m above the plane: it lands after 0.25 s, so every run has contact
BASE = load_preset("plane").with_values({"body.n": 3, "body.center": [0, 1.3, 0], "body.rotation": 0.0,
                                        "solver.duration": 0.4})
# explicit Euler is stable at 1 ms and diverges at 20 ms; implicit Euler is stable at both
VARY = ["integrator=explicit-euler,implicit-euler", "dt=0.001,0.02"]


def _sweep():
    return Sweep(BASE, [parse_vary(v) for v in VARY])


def physics(rows):
    """The rows without the timing columns: what must be identical bit for bit."""
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    out = {}
    for name, executor, workers in (("processes-1", "processes", 1), ("processes-2", "processes", 2),
                                    ("spawned-2", "processes", 2), ("dask", "dask", 2)):
        if executor == "dask" and not dask_available():
            continue
        folder = tmp_path_factory.mktemp(name)
        # another thread alive (as in a GUI) makes the workers spawned, not forked
        release = threading.Event()
        other = threading.Thread(target=release.wait, daemon=True)
        if name == "spawned-2":
            other.start()
        try:
            out[name] = (folder, run_sweep(_sweep(), folder, executor=executor, workers=workers),
                         start_method())
        finally:
            release.set()
            other.join() if other.is_alive() else None
    return out


def test_the_table_is_the_same_bit_for_bit_from_every_executor(tables):
    assert dask_available(), "the tests need Dask distributed (pip install '.[test]')"
    reference = physics(tables["processes-1"][1]["rows"])
    assert [r["index"] for r in reference] == list(range(4))
    assert tables["spawned-2"][2] == "spawn"
    for name, (folder, result, _method) in tables.items():
        assert physics(result["rows"]) == reference, name
        with open(folder / "runs.csv", newline="") as f:
            csv_rows = list(csv.DictReader(f))
        assert [int(r["index"]) for r in csv_rows] == list(range(4))  # sorted by grid index
        # floats are written exactly: the CSV reads back to the same numbers
        assert [float(r["energy_max_rel"]) for r in csv_rows] == [r["energy_max_rel"] for r in result["rows"]]


def test_records_agree_with_a_direct_run_of_the_core(tables):
    rows = tables["processes-2"][1]["rows"]
    points = build_points(BASE, _sweep().parameters)
    for row, point in zip(rows, points):
        sim = Simulation.from_scene(point.scene)
        e_start = sim.energies()["total"]
        steps = int(round(point.scene.solver.duration / point.scene.solver.dt))
        try:
            sim.step(steps)
            diverged_at = None
        except SimulationDiverged as exc:
            diverged_at = exc.time
        assert row["diverged_at"] == diverged_at and row["steps"] == sim.steps
        assert row["energy_start"] == e_start
        assert row["kinetic_final"] == sim.energies()["kinetic"]
        if point.scene.solver.integrator == "implicit-euler":
            assert row["newton_iterations"] == sim.stats["newton_iterations"] > 0
            assert row["cg_iterations"] == sim.stats["cg_iterations"] > 0
        else:
            assert row["newton_iterations"] is None and row["cg_iterations"] is None


def test_a_diverging_point_is_recorded_with_its_time_and_the_sweep_goes_on(tables):
    rows = tables["processes-2"][1]["rows"]
    by = {(r["integrator"], r["dt"]): r for r in rows}
    bad = by[("explicit-euler", 0.02)]
    assert bad["status"] == "diverged" and bad["diverged"] is True
    # it diverged in the run, after at least one finite step, at the time of its last good state
    assert 0.02 <= bad["diverged_at"] < 0.4
    assert bad["diverged_at"] == pytest.approx(bad["steps"] * 0.02, abs=1e-12)
    assert 0 < bad["suggested_dt"] < 0.02
    assert bad["energy_max_rel"] > 0.01  # it gained energy on its way out
    good = by[("explicit-euler", 0.001)]
    assert good["status"] == "ok" and good["steps"] == 400 and good["diverged_at"] is None
    # damped springs and contact only take energy away: a stable run gains (almost) none
    assert good["energy_max_rel"] < 1e-3 and good["energy_final_rel"] < 0
    assert good["max_penetration"] <= BASE.contact.tolerance
    for dt in (0.001, 0.02):  # the point after the diverging one ran too (implicit is stable)
        implicit = by[("implicit-euler", dt)]
        assert implicit["status"] == "ok" and implicit["energy_max_rel"] < 1e-3
    assert tables["processes-2"][1]["diverged"] == 1 and tables["processes-2"][1]["failed"] == 0


def test_a_failing_point_is_a_row_with_its_error():
    broken = dataclasses.replace(BASE, solver=dataclasses.replace(BASE.solver, integrator="leapfrog"))
    record = run_point((5, broken))
    assert record["index"] == 5 and record["status"] == "error"
    assert record["error"].startswith("ValueError: integrator: must be one of")
    assert record["diverged"] is None and record["wall_seconds"] >= 0


def _status_pixels(png):
    import matplotlib.image

    rgb = (matplotlib.image.imread(png)[..., :3] * 255).astype(int)
    near = lambda colour: (np.abs(rgb - colour).sum(axis=-1) < 12).sum()  # noqa: E731
    return near((0x4C, 0xAF, 0x50)), near((0xE5, 0x39, 0x35))  # plots.STATUS_COLOURS


def test_outputs_heat_map_parquet_and_manifest(tables):
    folder, result, _method = tables["processes-2"]
    assert [p.name for p in result["files"]] == ["runs.csv", "runs.parquet", "heatmap.png"]
    png = folder / "heatmap.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    green, red = _status_pixels(png)
    assert green > 2.5 * red > 3000  # three cells of four stable, one diverged
    import pyarrow.parquet as pq

    parquet = pq.read_table(folder / "runs.parquet").to_pylist()
    assert physics(parquet) == physics(result["rows"])
    manifest = (folder / "sweep.toml").read_text()
    assert "[[sweep.vary]]" in manifest and 'name = "integrator"' in manifest and "[scene.body]" in manifest


def test_resume_after_sigint_runs_only_the_missing_points(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = ["sweep", "--n", "4", "--duration", "1.5", "--vary", "spring-k=1500:3000:8",
            "--out", str(out), "--workers", "1", "--no-progress"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "softbody_app", *argv], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    journal = out / "runs.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if journal.exists() and len(journal.read_text().splitlines()) >= 2:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "--resume" in err
    before = read_journal(out)
    assert 2 <= len(before) < 8, "the sweep finished before the interrupt: make its points longer"
    assert (out / "runs.csv").exists()  # the finished points are already a table
    with open(journal, "a") as f:
        f.write('{"index": 7, "spring-k": 30')  # as if killed while writing a record
    capsys.readouterr()
    assert main(["sweep", "--resume", str(out), "--no-progress"]) == 0
    stdout = capsys.readouterr().out
    assert f"8 points ({8 - len(before)} run now" in stdout
    after = read_journal(out)
    assert sorted(after) == list(range(8))
    lines = (out / "runs.jsonl").read_text().splitlines()
    assert len(lines) == 8  # no point ran twice
    for index, record in before.items():
        assert after[index] == record  # wall_seconds too: not run again
    with open(out / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["index"]) for r in rows] == list(range(8))
    assert all(r["status"] == "ok" for r in rows)
    assert (out / "lines.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # one varied key: a line plot
    assert [float(r["spring-k"]) for r in rows] == list(parse_vary("spring-k=1500:3000:8").values)


def test_bench_sweep_section_times_both_ways_and_gets_the_same_table():
    from softbody_app.bench.sweep_bench import format_sweep_bench, run_sweep_bench

    result = run_sweep_bench(n=3, duration=0.05, workers=2)
    assert result["points"] == 36 and result["stable_points"] == 36 and result["same_table"]
    assert result["serial_seconds"] > 0 and result["ratio"] == result["parallel_seconds"] / result["serial_seconds"]
    assert f"Ratio {result['ratio']:.2f} (target <= 0.6" in format_sweep_bench(result)
