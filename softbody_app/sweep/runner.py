"""Run a sweep into a folder: the manifest first, each point's record as it finishes, then the tables and plots."""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..core.errors import SceneError
from ..fileio import atomic_path
from . import executors, plots, table
from .columns import DEFAULT_METRIC
from .folder import SweepFolder
from .grid import build_points
from .manifest import MANIFEST, write_manifest


@dataclass
class Sweep:
    """What to run: a base scene and the varied parameters (their product is the grid)."""
    scene: object
    parameters: list
    command: str = "softbody sweep"
    argv: list = field(default_factory=list)


def _preload_output_libraries() -> None:
    """Import what ``write_outputs`` needs (matplotlib, pyarrow: about a second on this host) in a
    thread while the workers run, instead of after the last point.  Started once the first
    record is in, so forked workers never copy a half-done import."""
    def load():
        for name in ("matplotlib.figure", "matplotlib.colors", "matplotlib.backends.backend_agg",
                     "pyarrow", "pyarrow.parquet"):
            try:
                __import__(name)
            except ImportError:  # pyarrow is optional; write_outputs says what it wrote
                pass

    threading.Thread(target=load, name="sweep-preload", daemon=True).start()


def run_tasks(tasks, executor: str, workers=None, scheduler=None):
    if executor == "processes":
        return executors.run_processes(tasks, workers)
    if executor == "dask":
        return executors.run_dask(tasks, scheduler, workers)
    raise ValueError(f"executor: must be one of {', '.join(executors.EXECUTOR_NAMES)} (got {executor!r})")


def run_sweep(sweep: Sweep, out_dir, *, executor="processes", workers=None, scheduler=None,
              metric=DEFAULT_METRIC, resume=False, progress=None, folder=None, points=None,
              fingerprint=None) -> dict:
    """Run every point not yet in ``out_dir``'s journal; write runs.csv (and .parquet) and the plot.

    ``progress``: a ``SweepProgress`` factory ``(total, already) -> progress``, or None for none.
    A KeyboardInterrupt stops the workers and propagates after the tables of the finished
    points are written; ``resume=True`` then runs only the missing points.  ``folder``: the
    ``SweepFolder`` already taken (else it is taken here: ``SceneError`` if another sweep
    holds it); ``points``: the grid already built; ``fingerprint``: the manifest's, on resume.
    A new sweep that fails before its first point (an executor that cannot start) removes
    what it wrote.  A file that cannot be written raises ``table.OutputError`` naming it.
    """
    out_dir = Path(out_dir)
    owner = folder or SweepFolder(out_dir, "--resume" if resume else "--out").take(new=not resume)
    records = {}
    try:
        if points is None:
            points = build_points(sweep.scene, sweep.parameters)
        if resume:
            if fingerprint is None:
                raise SceneError(f"--resume: {out_dir / MANIFEST} gives no fingerprint")
            records.update(table.read_journal(out_dir, repair=True, points=points,
                                              fingerprint=fingerprint))
        else:
            options = {"executor": executor, "metric": metric}
            if workers:
                options["workers"] = workers
            if scheduler:
                options["scheduler"] = scheduler
            journal = out_dir / table.JOURNAL
            with table.writing(journal):
                journal.write_text("", encoding="utf-8")
            fingerprint = write_manifest(out_dir, command=sweep.command, argv=sweep.argv,
                                         scene=sweep.scene, parameters=sweep.parameters,
                                         options=options)
        result = _run(sweep, out_dir, points, records, fingerprint, executor, workers, scheduler,
                      metric, progress)
        return result
    except BaseException as exc:
        # no point finished: a new sweep leaves the folder as it found it, so the retry is not refused
        owner.release(remove=not resume and not records and not isinstance(exc, KeyboardInterrupt))
        raise
    finally:
        if folder is None:
            owner.release()


def _run(sweep, out_dir, points, records, fingerprint, executor, workers, scheduler, metric,
         progress) -> dict:
    todo = [(p.index, p.scene) for p in points if p.index not in records]
    bar = progress(len(points), len(records)) if progress else None
    if bar:
        bar.show(force=True)
    names = [p.name for p in sweep.parameters]
    start = time.perf_counter()
    ran = 0
    results = run_tasks(todo, executor, workers, scheduler)
    try:
        for record in results:
            if ran == 0:
                _preload_output_libraries()
            point = points[record["index"]]
            record = {"index": point.index, "sweep": fingerprint, **point.values, **record}
            table.append_record(out_dir, record)
            records[point.index] = record
            ran += 1
            if bar:
                bar.record(record)
    except BaseException:
        _stop(results, bar)
        if records:  # the finished points are a table already; the first failure is the one told
            try:
                write_outputs(out_dir, sweep.parameters, records, metric)
            except table.OutputError:
                pass
        raise
    _stop(results, bar)
    files = write_outputs(out_dir, sweep.parameters, records, metric)
    rows = table.sorted_rows(records, names)
    return {"points": len(points), "ran": ran, "rows": rows, "files": files,
            "diverged": sum(r["status"] == "diverged" for r in rows),
            "failed": sum(r["status"] == "error" for r in rows),
            "wall_seconds": time.perf_counter() - start}


def _stop(results, bar) -> None:
    results.close()  # ends the workers now, also when a Ctrl-C arrived outside the executor
    if bar:
        bar.close()


def write_outputs(out_dir, parameters, records, metric) -> list:
    """runs.csv, runs.parquet (with pyarrow) and heatmap.png (two keys) or lines.png (one).

    Each is written to a temporary file and renamed when whole: a full disk leaves the
    previous file, never a truncated one, and raises ``table.OutputError`` naming the file.
    """
    out_dir = Path(out_dir)
    names = [p.name for p in parameters]
    cols = table.columns(names)
    rows = table.sorted_rows(records, names)
    files = [out_dir / "runs.csv"]
    table.write_csv(files[0], rows, cols)
    if table.write_parquet(out_dir / "runs.parquet", rows, cols):
        files.append(out_dir / "runs.parquet")
    plot = None
    if rows and len(parameters) == 2:
        plot = lambda path: plots.heat_map(rows, parameters, metric, path)  # noqa: E731
        files.append(out_dir / "heatmap.png")
    elif rows and len(parameters) == 1:
        plot = lambda path: plots.line_plot(rows, parameters[0], metric, path)  # noqa: E731
        files.append(out_dir / "lines.png")
    if plot is not None:
        with table.writing(files[-1]), atomic_path(files[-1]) as temp:
            plot(temp)
    return files
