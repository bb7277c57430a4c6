"""``softbody sweep`` under a full disk, a second sweep, a foreign journal, a hand-edited
sweep.toml, a bad scheduler, an unwritable --out, a huge grid, a multi-body preset and a
point ``simulate`` would refuse; and ``bench --cache`` checked before any work.

Each test reproduces the failure and asserts the outcome: the exit code, one line naming
the file or flag, and what is (or is not) left in the folder.  Tiny bodies, short runs.
"""
from __future__ import annotations

import csv
import errno
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from softbody_app.cli.main import main
from softbody_app.core import Simulation, SceneError, load_preset
from softbody_app.sweep import table
from softbody_app.sweep.folder import LOCK
from softbody_app.sweep.grid import MAX_POINTS, build_points, parse_vary
from softbody_app.sweep.manifest import read_manifest
from softbody_app.sweep.runner import write_outputs

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--n", "3", "--duration", "0.02", "--workers", "1", "--no-progress"]


def run(argv, capsys):
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def one_line(code, err, needle):
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("softbody ") and needle in err, err


def subprocess_env():
    return dict(os.environ, PYTHONPATH=str(ROOT))


def softbody(*argv, **kwargs):
    return subprocess.run([sys.executable, "-m", "softbody_app", *argv], env=subprocess_env(),
                          capture_output=True, text=True, timeout=120, **kwargs)


def listing(folder: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished two-point sweep (dt) and another (friction), each in its own folder."""
    base = tmp_path_factory.mktemp("finished")
    out = {}
    for name, vary in (("dt", "dt=0.001,0.002"), ("friction", "friction=0,1")):
        folder = base / name
        assert main(["sweep", *TINY, "--vary", vary, "--out", str(folder)]) == 0
        out[name] = folder
    return out


def copy_of(folder: Path, tmp_path: Path) -> Path:
    target = tmp_path / folder.name
    shutil.copytree(folder, target)
    return target


# --- 1. a full disk ---------------------------------------------------------------------------
class FailingWriter:
    """A csv writer whose disk fills up after the header: the row write raises ENOSPC."""

    def __init__(self, f, **_kwargs):
        self.f = f
        self.rows = 0

    def writerow(self, row):
        if self.rows == 1:
            self.f.flush()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.f.write(",".join(map(str, row)) + "\n")
        self.rows += 1


def test_a_writer_failing_mid_file_keeps_the_old_table_and_names_it(finished, tmp_path, monkeypatch):
    folder = copy_of(finished["dt"], tmp_path)
    before = listing(folder)
    records = table.read_journal(folder)
    monkeypatch.setattr(table.csv, "writer", FailingWriter)
    with pytest.raises(table.OutputError) as caught:
        write_outputs(folder, [parse_vary("dt=0.001,0.002")], records, "steps")
    assert caught.value.path == folder / "runs.csv"
    assert str(caught.value) == f"writing {str(folder / 'runs.csv')!r} failed (No space left on device)"
    assert listing(folder) == before  # the good runs.csv is whole, and no temporary file is left


def _limited(limit):
    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit is EFBIG, not a kill
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


@pytest.mark.parametrize("limit, name", [(300, "runs.csv"), (1500, "runs.parquet"), (10000, "lines.png")])
def test_a_full_disk_on_resume_is_one_line_and_the_old_file_survives(finished, tmp_path, limit, name):
    folder = copy_of(finished["dt"], tmp_path)
    sizes = {n: len(b) for n, b in listing(folder).items()}
    written_first = ("runs.csv", "runs.parquet", "lines.png")  # the order write_outputs writes them
    assert sizes[name] > limit
    assert all(sizes[n] <= limit for n in written_first[:written_first.index(name)])
    if name == "runs.csv":
        (folder / "runs.csv").unlink()  # as if the sweep was interrupted before its table
    before = listing(folder)
    result = softbody("sweep", "--resume", str(folder), "--no-progress", preexec_fn=_limited(limit))
    one_line(result.returncode, result.stderr, f"writing {str(folder / name)!r} failed (")
    assert "File too large" in result.stderr and "--resume" in result.stderr
    after = listing(folder)
    assert sorted(after) == sorted(before)  # no runs.csv of 0 bytes, no temporary file
    assert after.get(name) == before.get(name) and after["runs.jsonl"] == before["runs.jsonl"]


def test_a_full_disk_at_the_start_leaves_no_folder(tmp_path):
    out = tmp_path / "new"
    result = softbody("sweep", *TINY, "--vary", "dt=0.001,0.002", "--out", str(out),
                      preexec_fn=_limited(300))  # sweep.toml is over a kB
    one_line(result.returncode, result.stderr, f"writing {str(out / 'sweep.toml')!r} failed")
    assert not out.exists()


# --- 2. two sweeps into one folder ------------------------------------------------------------
def test_two_sweeps_started_together_one_owns_the_folder(tmp_path):
    out = tmp_path / "shared"
    grids = {"dt": "dt=0.001,0.002", "friction": "friction=0,0.5,1"}
    procs = {name: subprocess.Popen([sys.executable, "-m", "softbody_app", "sweep", *TINY, "--vary", vary,
                                     "--out", str(out)], env=subprocess_env(), stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
             for name, vary in grids.items()}
    results = {name: (p.wait(120), p.stderr.read()) for name, p in procs.items()}
    codes = sorted(code for code, _ in results.values())
    assert codes == [0, 2], results
    winner = next(name for name, (code, _) in results.items() if code == 0)
    loser = next(name for name, (code, _) in results.items() if code == 2)
    err = results[loser][1]
    assert err.count("\n") == 1 and ("in use by another softbody sweep" in err or "is not empty" in err), err
    # every file describes the winner's grid alone
    saved = read_manifest(out)
    assert [p.name for p in saved["parameters"]] == [winner]
    with open(out / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(parse_vary(grids[winner]).values) and all(winner in r for r in rows)
    assert {json.loads(line)["sweep"] for line in (out / "runs.jsonl").read_text().splitlines()} == \
        {saved["fingerprint"]}


def test_a_sweep_whose_folder_is_locked_is_refused_without_touching_it(finished, tmp_path):
    folder = copy_of(finished["dt"], tmp_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", (
        "import fcntl, os, sys, time\n"
        "fds = [os.open(os.path.join(d, '.sweep.lock'), os.O_RDWR | os.O_CREAT) for d in sys.argv[1:]]\n"
        "[fcntl.flock(fd, fcntl.LOCK_EX) for fd in fds]\n"
        "print('locked', flush=True)\n"
        "time.sleep(60)\n"), str(folder), str(empty)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "locked\n"
        before = listing(folder), listing(empty)
        resumed = softbody("sweep", "--resume", str(folder), "--no-progress")
        one_line(resumed.returncode, resumed.stderr, "is in use by another softbody sweep")
        started = softbody("sweep", *TINY, "--vary", "dt=0.001", "--out", str(empty))
        one_line(started.returncode, started.stderr, "is in use by another softbody sweep")
        assert (listing(folder), listing(empty)) == before
    finally:
        holder.kill()
        holder.wait()


# --- 3. a journal that is not this sweep's ----------------------------------------------------
def test_resume_with_another_sweeps_journal_is_refused_and_runs_nothing(finished, tmp_path, capsys):
    folder = copy_of(finished["dt"], tmp_path)
    shutil.copy(finished["friction"] / "runs.jsonl", folder / "runs.jsonl")
    before = listing(folder)
    code, _out, err = run(["sweep", "--resume", str(folder), "--no-progress"], capsys)
    one_line(code, err, "line 1 belongs to another sweep")
    assert listing(folder) == before


@pytest.mark.parametrize("change, needle", [
    (lambda r: r.update(index=-1), "index must be an integer in 0..1 (got -1)"),
    (lambda r: r.update(index=2), "index must be an integer in 0..1 (got 2)"),
    (lambda r: r.update(index="0"), "index must be an integer"),
    (lambda r: r.update(dt=0.5), "point 0's values {'dt': 0.5} are not the grid's {'dt': 0.001}"),
    (lambda r: r.update(status="fine"), "status must be ok, diverged or error"),
    (lambda r: r.pop("sweep"), "belongs to another sweep"),
])
def test_a_journal_line_must_prove_it_is_one_of_the_grids_points(finished, tmp_path, change, needle):
    folder = copy_of(finished["dt"], tmp_path)
    saved = read_manifest(folder)
    points = build_points(saved["scene"], saved["parameters"])
    lines = (folder / "runs.jsonl").read_text().splitlines()
    first = json.loads(lines[0])
    change(first)
    (folder / "runs.jsonl").write_text(json.dumps(first) + "\n" + lines[1] + "\n")
    with pytest.raises(table.JournalError, match="line 1") as caught:
        table.read_journal(folder, repair=True, points=points, fingerprint=saved["fingerprint"])
    assert needle in str(caught.value)
    # the good journal reads back whole; a torn last line is the only one dropped silently
    (folder / "runs.jsonl").write_text("\n".join(lines) + "\n" + '{"index": 1, "dt"')
    records = table.read_journal(folder, repair=True, points=points, fingerprint=saved["fingerprint"])
    assert sorted(records) == [0, 1]
    assert (folder / "runs.jsonl").read_text() == "\n".join(lines) + "\n"


def test_a_duplicated_or_malformed_middle_line_is_refused(finished, tmp_path):
    folder = copy_of(finished["dt"], tmp_path)
    saved = read_manifest(folder)
    points = build_points(saved["scene"], saved["parameters"])
    lines = (folder / "runs.jsonl").read_text().splitlines()
    for text, needle in ((lines[0] + "\n" + lines[0] + "\n", "line 2: point 0 is recorded twice"),
                         ("[1, 2\n" + lines[1] + "\n", "line 1 is not a sweep record")):
        (folder / "runs.jsonl").write_text(text)
        with pytest.raises(table.JournalError, match=needle):
            table.read_journal(folder, points=points, fingerprint=saved["fingerprint"])


@pytest.mark.parametrize("name, needle", [
    ("runs.jsonl", "runs.jsonl is not a regular file"),
    ("sweep.toml", "holds no sweep.toml"),
    (".sweep.lock", ".sweep.lock is not a regular file"),
])
def test_a_fifo_in_place_of_a_sweep_file_is_one_line_not_a_hang(finished, tmp_path, capsys, name, needle):
    folder = copy_of(finished["dt"], tmp_path)
    (folder / name).unlink()
    os.mkfifo(folder / name)  # reading it would wait for a writer for ever
    before = sorted(os.listdir(folder))
    code, _o, err = run(["sweep", "--resume", str(folder), "--no-progress"], capsys)
    one_line(code, err, needle)
    assert sorted(os.listdir(folder)) == before


# --- 4. output folders checked before any work ------------------------------------------------
@pytest.mark.parametrize("out, needle", [
    ("/proc/sw", "--out: cannot create '/proc/sw'"),
    ("/proc/self/sw", "--out: cannot create '/proc/self/sw'"),
    ("", "--out: give the output folder"),
])
def test_an_out_folder_that_cannot_be_made_is_one_line(out, needle, capsys):
    code, _o, err = run(["sweep", *TINY, "--vary", "dt=0.001", "--out", out], capsys)
    one_line(code, err, needle)
    assert not Path("/proc/sw").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_a_read_only_out_folder_is_one_line_and_left_empty(tmp_path, capsys):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        code, _o, err = run(["sweep", *TINY, "--vary", "dt=0.001", "--out", str(folder)], capsys)
        one_line(code, err, f"--out: cannot write to {str(folder)!r}")
        assert list(folder.iterdir()) == []
    finally:
        folder.chmod(0o755)


@pytest.mark.parametrize("cache, needle", [
    ("/proc/nope", "--cache: cannot write to '/proc/nope'"),
    ("/proc/nope/deeper", "--cache: cannot write to '/proc/nope/deeper'"),
    ("", "--cache: must be a folder name"),
])
def test_bench_cache_is_checked_before_any_work(cache, needle, tmp_path, capsys):
    out = tmp_path / "bench"
    code, _o, err = run(["bench", "--only", "work-precision", "--quick", "--out", str(out),
                         "--cache", cache, "--no-progress"], capsys)
    one_line(code, err, needle)
    assert not out.exists()  # refused before the bench made its folder


def test_bench_cache_that_is_a_file_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    code, _o, err = run(["bench", "--only", "work-precision", "--out", str(tmp_path / "b"),
                         "--cache", str(tmp_path / "file" / "sub")], capsys)
    one_line(code, err, "is not a directory")


# --- 5. sweep.toml edited, and schedulers -----------------------------------------------------
@pytest.mark.parametrize("edit, needle", [
    (lambda t: t.replace('executor = "processes"', 'executor = "bogus"'),
     "sweep.executor: must be one of processes, dask (got 'bogus')"),
    (lambda t: t.replace("workers = 1", 'workers = "2"'),
     "sweep.workers: must be an integer >= 1 (got '2')"),
    (lambda t: t.replace('executor = "processes"', 'executor = "processes"\nfrobnicate = 1'),
     "sweep.frobnicate: unknown key"),
    (lambda t: t.replace('executor = "processes"', 'executor = "processes"\nscheduler = "::::"'),
     "sweep.scheduler: must be a Dask scheduler address"),
    (lambda t: t.replace("values = [0.001, 0.002]", "values = [0.001, 0.5]"),
     "sweep.vary[0].values: must be the values of its spec '0.001,0.002'"),
    (lambda t: t.replace('name = "dt"', 'name = "dtt"'), "sweep.vary[0]: --vary dtt=0.001,0.002: unknown scene key"),
    (lambda t: t + "\n[extra]\nx = 1\n", "extra: unknown table"),
    (lambda t: t.replace("[scene.solver]", "[scene.solver]\nwobble = 2"), "scene:"),
    (lambda t: t[: len(t) // 3], "sweep.toml"),
    (lambda t: t.replace("duration = 0.02", "duration = 0.03"),
     "sweep.fingerprint: the scene or grid was changed after the sweep started"),
])
def test_a_changed_sweep_toml_is_one_line_naming_the_key(finished, tmp_path, capsys, edit, needle):
    folder = copy_of(finished["dt"], tmp_path)
    manifest = folder / "sweep.toml"
    manifest.write_text(edit(manifest.read_text()))
    before = listing(folder)
    code, _o, err = run(["sweep", "--resume", str(folder), "--no-progress"], capsys)
    one_line(code, err, needle)
    assert listing(folder) == before


@pytest.mark.parametrize("address", ["::::", "http://localhost:8786", "tcp://host:99999", "tcp://a b:1"])
def test_a_malformed_scheduler_is_one_line_and_no_folder(address, tmp_path, capsys):
    out = tmp_path / "out"
    code, _o, err = run(["sweep", *TINY, "--vary", "dt=0.001", "--out", str(out), "--executor", "dask",
                         "--scheduler", address], capsys)
    one_line(code, err, "--scheduler:")
    assert not out.exists()


def test_an_unreachable_scheduler_fails_in_seconds_and_the_retry_is_not_refused(tmp_path, capsys):
    from softbody_app.sweep.executors import SCHEDULER_TIMEOUT_SECONDS

    assert SCHEDULER_TIMEOUT_SECONDS <= 10
    out = tmp_path / "out"
    argv = ["sweep", *TINY, "--vary", "dt=0.001", "--out", str(out), "--executor", "dask",
            "--scheduler", "tcp://127.0.0.1:9"]  # the discard port: nothing listens
    code, _o, err = run(argv, capsys)
    one_line(code, err, "--scheduler: cannot reach 'tcp://127.0.0.1:9'")
    assert not out.exists()
    out.mkdir()  # the retry into a folder the user made meanwhile: left empty again
    code, _o, err = run(argv, capsys)
    one_line(code, err, "--scheduler: cannot reach")
    assert list(out.iterdir()) == []


# --- 6. huge grids, refused from their counts -------------------------------------------------
def test_a_grid_over_the_cap_is_refused_before_any_scene_is_built(tmp_path, capsys, monkeypatch):
    import softbody_app.sweep.grid as grid

    built = []
    monkeypatch.setattr(grid, "apply_values", lambda *a: built.append(a))
    out = tmp_path / "out"
    code, _o, err = run(["sweep", "--vary", "dt=0.001:0.002:3000", "--vary", "friction=0:1:3000",
                         "--out", str(out)], capsys)
    one_line(code, err, f"the grid has 3000 x 3000 = 9000000 points; allowed: at most {MAX_POINTS}")
    assert built == [] and not out.exists()
    # a range of 10^12 values would need 8 TB to list: refused from its count
    code, _o, err = run(["sweep", "--vary", "dt=0.001:0.002:1000000000000", "--out", str(out)], capsys)
    one_line(code, err, f"a range has at most {MAX_POINTS} values")


def test_the_cap_itself_is_a_valid_grid():
    params = [parse_vary("dt=0.001:0.002:100"), parse_vary(f"friction=0:1:{MAX_POINTS // 100}")]
    points = build_points(load_preset("plane").with_values({"body.n": 2}), params)
    assert len(points) == MAX_POINTS and points[-1].values == {"dt": 0.002, "friction": 1.0}
    with pytest.raises(SceneError, match="points; allowed"):
        build_points(load_preset("plane"), params + [parse_vary("restitution=0,1")])


# --- 7. multi-body presets ----------------------------------------------------------------------
def test_flag_names_and_body_keys_vary_the_first_body_of_two_cubes():
    base = load_preset("two-cubes")
    for vary in ("bodies.0.n=3,4", "n=3,4"):
        points = build_points(base, [parse_vary(vary)])
        assert [p.scene.bodies[0].n for p in points] == [3, 4]
        assert all(p.scene.bodies[1] == base.bodies[1] for p in points)
    (point,) = build_points(base, [parse_vary("spring-k=1234")])
    springs = point.scene.bodies[0].springs
    assert springs.structural.stiffness == springs.shear.stiffness == springs.bending.stiffness == 1234
    assert point.scene.bodies[1] == base.bodies[1]
    (point,) = build_points(base, [parse_vary("bodies.1.mass=2.5")])
    assert point.scene.bodies[1].mass == 2.5 and point.scene.bodies[0] == base.bodies[0]


def test_a_two_cubes_sweep_runs_and_matches_simulate(tmp_path, capsys):
    out = tmp_path / "two"
    code, stdout, err = run(["sweep", "--preset", "two-cubes", "--duration", "0.02", "--workers", "1",
                             "--no-progress", "--vary", "bodies.0.n=3,4", "--out", str(out)], capsys)
    assert code == 0, err
    with open(out / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["status"] for r in rows] == ["ok", "ok"]
    for row, n in zip(rows, (3, 4)):
        sim = Simulation.from_scene(load_preset("two-cubes").with_values({"body.n": n, "solver.duration": 0.02}))
        e_start = sim.energies()["total"]
        sim.step(20)
        assert float(row["energy_start"]) == e_start and int(row["steps"]) == 20
        assert float(row["kinetic_final"]) == sim.energies()["kinetic"]
    assert rows[0]["energy_start"] != rows[1]["energy_start"]  # a heavier first cube
    code, _o, err = run(["sweep", "--resume", str(out), "--no-progress"], capsys)
    assert code == 0, err  # its sweep.toml (a scene of [[bodies]]) reads back


# --- 8. the same preflight as simulate ----------------------------------------------------------
@pytest.mark.parametrize("flags, vary, needle", [
    (["--duration", "0.1"], "dt=0.001,0.5", "solver.dt: must be at most solver.duration"),
    ([], "center=0,5,0;0,-52,0", "m inside collider colliders[0] (plane)"),
    ([], "velocity=0,0,0;2000,0,0", "exceeds the divergence speed limit"),
])
def test_a_point_simulate_refuses_is_refused_up_front(flags, vary, needle, tmp_path, capsys):
    out = tmp_path / "out"
    code, _o, err = run(["sweep", "--n", "3", *flags, "--vary", vary, "--out", str(out)], capsys)
    one_line(code, err, needle)
    assert "--vary: grid point 1" in err
    assert not out.exists()
    # simulate refuses the same point for the same reason
    bad = vary.split("=")[1].replace(";", ",").split(",")
    flag = "--" + vary.split("=")[0]
    value = bad[-1] if flag == "--dt" else ",".join(bad[3:])
    code, _o, err = run(["simulate", "--n", "3", *flags, flag, value], capsys)
    one_line(code, err, needle)


# --- a real small disk and a read-only one (a private tmpfs in a user namespace) ---------------
NAMESPACE_SCRIPT = r'''
import json, os, subprocess, sys
mnt, mode = sys.argv[1:3]
subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8k", "tmpfs", mnt], check=True)
sweep = [sys.executable, "-m", "softbody_app", "sweep", "--n", "3", "--duration", "0.02",
         "--workers", "1", "--no-progress"]
def listing(folder):
    return {n: len(open(os.path.join(folder, n), "rb").read()) for n in sorted(os.listdir(folder))}
out = {}
if mode == "full":
    folder = os.path.join(mnt, "sw")
    # two 4 kB pages: sweep.toml and runs.jsonl fit, runs.csv does not
    first = subprocess.run(sweep + ["--vary", "dt=0.001,0.002,0.004", "--out", folder],
                           capture_output=True, text=True)
    out["first"] = [first.returncode, first.stderr, listing(folder)]
    subprocess.run(["mount", "-o", "remount,size=1m", mnt], check=True)  # space freed
    second = subprocess.run(sweep[:4] + ["--resume", folder, "--no-progress"], capture_output=True, text=True)
    out["second"] = [second.returncode, second.stderr, second.stdout, listing(folder),
                     open(os.path.join(folder, "runs.csv")).read()]
else:
    os.mkdir(os.path.join(mnt, "empty"))
    subprocess.run(["mount", "-o", "remount,ro", mnt], check=True)
    for name in ("empty", "new"):
        run = subprocess.run(sweep + ["--vary", "dt=0.001", "--out", os.path.join(mnt, name)],
                             capture_output=True, text=True)
        out[name] = [run.returncode, run.stderr]
    out["left"] = sorted(os.listdir(mnt)) + sorted(os.listdir(os.path.join(mnt, "empty")))
print(json.dumps(out))
'''


def in_namespace(tmp_path, mode):
    if not shutil.which("unshare") or subprocess.run(["unshare", "-Urm", "true"]).returncode != 0:
        pytest.skip("no user namespaces here (unshare -Urm) for a private tmpfs")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    result = subprocess.run(["unshare", "-Urm", sys.executable, "-c", NAMESPACE_SCRIPT, str(mnt), mode],
                            env=subprocess_env(), capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.splitlines()[-1]), mnt


def test_a_disk_that_fills_up_keeps_every_finished_point_and_resume_finishes(tmp_path):
    found, mnt = in_namespace(tmp_path, "full")
    code, err, files = found["first"]
    folder = str(mnt / "sw")
    one_line(code, err, f"writing {folder + '/runs.csv'!r} failed (No space left on device)")
    assert f"--resume {folder}" in err
    assert "runs.csv" not in files and not [n for n in files if ".part" in n]  # no 0-byte table
    assert files["runs.jsonl"] > 0 and files["sweep.toml"] > 0
    code, err, stdout, files, text = found["second"]
    assert code == 0, err
    assert "3 points (0 run now" in stdout  # every point was kept in the journal
    rows = list(csv.DictReader(text.splitlines()))
    assert [r["dt"] for r in rows] == ["0.001", "0.002", "0.004"] and all(r["status"] == "ok" for r in rows)


def test_a_read_only_file_system_is_one_line_and_nothing_is_left(tmp_path):
    found, mnt = in_namespace(tmp_path, "ro")
    for name, needle in (("empty", "cannot write to"), ("new", "cannot create")):
        code, err = found[name]
        one_line(code, err, f"--out: {needle} {str(mnt / name)!r} (Read-only file system)")
    assert found["left"] == ["empty"]


def test_a_long_sweep_says_its_estimate_before_it_starts(tmp_path):
    out = tmp_path / "long"
    proc = subprocess.Popen([sys.executable, "-m", "softbody_app", "sweep", "--n", "2", "--duration", "0.01",
                             "--workers", "1", "--no-progress", "--vary", "n=2,3", "--vary", "dt=1e-8",
                             "--out", str(out)], env=subprocess_env(), stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        # a million steps a point: the sum of simulate's estimates, said before the first point runs
        from softbody_app.core import preflight

        base = load_preset("plane").with_values({"solver.duration": 0.01, "solver.dt": 1e-8})
        seconds = sum(preflight.estimate(base.with_values({"body.n": n})).seconds for n in (2, 3))
        assert seconds > preflight.LONG_RUN_SECONDS
        assert line == (f"softbody sweep: estimate: 2 points, about {preflight.format_seconds(seconds)} of "
                        f"stepping on 1 worker (stop with Ctrl+C; finish later with --resume)\n")
        assert not (out / "runs.jsonl").exists() or (out / "runs.jsonl").read_text() == ""
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and err.count("\n") == 1, err
    if "nothing was written" in err:  # stopped before sweep.toml: no folder left to resume
        assert not out.exists()
    else:
        assert f"finish with softbody sweep --resume {out}" in err and (out / "sweep.toml").exists()


def test_a_reference_cache_that_cannot_be_written_costs_a_recomputation_not_the_bench(tmp_path, monkeypatch,
                                                                                      capsys):
    from softbody_app.bench import reference

    scene = load_preset("free").with_values({"body.n": 2})
    x_good, v_good, _info = reference.reference_final_state(scene, 0.05, tmp_path / "good")

    def full_disk(path, **_arrays):
        Path(path).write_bytes(b"PK\x03\x04 half a zip")  # the disk fills up mid-file
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(reference.np, "savez", full_disk)
    cache = tmp_path / "full"
    x, v, info = reference.reference_final_state(scene, 0.05, cache)
    assert (x == x_good).all() and (v == v_good).all() and not info["cached"]
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--cache: could not save the reference" in err and "No space left" in err
    assert list(cache.iterdir()) == []  # no half-written reference for the next run to trust
