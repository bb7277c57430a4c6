"""``softbody sweep``: run a scene over a grid of parameter values, on every core or a Dask cluster."""
from __future__ import annotations

import shlex
import sys
from pathlib import Path

from ..core.errors import SceneError
from ..sweep.columns import DEFAULT_METRIC, METRICS
from .failure import fail
from .scene_args import SCENE_FLAGS, add_scene_arguments, scene_from_args

EXECUTORS = ("processes", "dask")


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "sweep", help="run a scene over a grid of parameter values, on every core or a Dask cluster",
        description="Run a scene over the product of the --vary values; write runs.csv, runs.parquet, "
                    "sweep.toml and a heat map (two keys) or line plot (one) into --out. "
                    "Exit codes: 0 done (diverged points are rows), 2 bad input, a folder in use, "
                    "a file that cannot be written or a worker that died, 130/143 stopped by SIGINT/SIGTERM "
                    "(finish with --resume).")
    add_scene_arguments(parser)
    group = parser.add_argument_group("sweep")
    group.add_argument("--vary", action="append", metavar="KEY=VALUES", default=[],
                       help="a scene key (solver.dt, springs.shear.stiffness, colliders[0].radius, or a "
                            "flag name: dt, spring-k, friction, terrain ...) and its values: a comma "
                            "list, start:stop:count or start:stop:log:count; vectors as X,Y,Z;X,Y,Z. "
                            "Repeat for a grid")
    group.add_argument("--out", metavar="DIR", help="output folder (new, or empty)")
    group.add_argument("--resume", metavar="DIR",
                       help="finish the interrupted sweep in DIR (its sweep.toml), running only the "
                            "points not yet done")
    group.add_argument("--executor", choices=EXECUTORS, default=None,
                       help="processes: worker processes on this machine (default); dask: a Dask "
                            "cluster (--scheduler), or a LocalCluster without one")
    group.add_argument("--workers", type=int, default=None, metavar="N",
                       help="worker processes (default: every core; with --scheduler the cluster's own)")
    group.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler, e.g. tcp://HOST:8786")
    group.add_argument("--metric", choices=METRICS, default=None,
                       help="what the heat map's second panel and the line plot show "
                            f"(default {DEFAULT_METRIC})")
    group.add_argument("--no-progress", action="store_true", help="do not show the progress bar")
    parser.set_defaults(run=run)
    return parser


def _fail(message: str, code: int = 2) -> int:
    return fail("sweep", message, code)


def _scene_flags_given(args) -> list:
    given = [f"--{name.replace('_', '-')}" for name in SCENE_FLAGS if getattr(args, name, None) is not None]
    given += [f"--{name}" for name in ("scene", "preset", "terrain") if getattr(args, name, None) is not None]
    return given + (["--vary"] if args.vary else [])


def run(args) -> int:
    from ..sweep import executors
    from ..sweep.folder import SweepFolder
    from ..sweep.grid import build_points, check_size, parse_vary
    from ..sweep.manifest import read_manifest, scheduler_problem
    from ..sweep.progress import SweepProgress
    from ..sweep.runner import Sweep, run_sweep
    from ..sweep.table import OutputError

    if args.workers is not None and args.workers < 1:
        return _fail(f"--workers: must be an integer >= 1 (got {args.workers})")
    if args.scheduler is not None:
        problem = scheduler_problem(args.scheduler)
        if problem:
            return _fail(f"--scheduler: {problem}")
    fingerprint = None
    if args.resume == "":
        return _fail("--resume: must be a sweep folder (got an empty path)")
    if args.resume:
        given = _scene_flags_given(args) + (["--out"] if args.out else [])
        if given:
            return _fail(f"--resume: takes the scene and grid from its sweep.toml, not {given[0]}")
        out = Path(args.resume)
        try:
            saved = read_manifest(out)
            check_size(saved["parameters"])
        except SceneError as exc:
            return _fail(str(exc))
        sweep = Sweep(saved["scene"], saved["parameters"], saved["command"], saved["argv"])
        options = saved["options"]
        fingerprint = saved["fingerprint"]
    else:
        if not args.vary:
            return _fail("--vary: give at least one KEY=VALUES (e.g. --vary dt=0.001,0.002)")
        if not args.out:
            return _fail("--out: give the output folder (or --resume DIR)")
        out = Path(args.out)
        problem = _out_problem(out)
        if problem:  # the cheap checks first: before a scene is loaded or a grid built
            return _fail(problem)
        try:
            parameters = [parse_vary(text) for text in args.vary]
            check_size(parameters)
            scene = scene_from_args(args)
        except SceneError as exc:
            return _fail(str(exc))
        argv = list(getattr(args, "argv", None) or ["sweep"])
        command = "softbody " + " ".join(shlex.quote(a) for a in argv)
        sweep = Sweep(scene, parameters, command, argv)
        options = {}
    executor = args.executor or options.get("executor", "processes")
    scheduler = args.scheduler or (options.get("scheduler") if executor == "dask" else None)
    workers = args.workers or options.get("workers")
    metric = args.metric or options.get("metric", DEFAULT_METRIC)
    if scheduler and executor != "dask":
        return _fail("--scheduler: needs --executor dask")
    if executor == "dask" and not executors.dask_available():
        return _fail('--executor dask: needs Dask distributed (pip install "softbody_app[cluster]")')

    folder = SweepFolder(out, "--resume" if args.resume else "--out")
    try:
        points = build_points(sweep.scene, sweep.parameters)  # every point checked before any runs
        folder.take(new=not args.resume)  # the folder's owner from here to the end
    except SceneError as exc:
        return _fail(str(exc))
    total = len(points)

    def progress(total_points, already):
        return SweepProgress(total_points, already, enabled=not args.no_progress)

    try:
        _say_estimate(points, workers, executor, scheduler)
        result = run_sweep(sweep, out, executor=executor, workers=workers, scheduler=scheduler,
                           metric=metric, resume=bool(args.resume), progress=progress,
                           folder=folder, points=points, fingerprint=fingerprint)
    except KeyboardInterrupt as exc:  # SIGINT, or SIGTERM as cli.stop.Interrupted
        from ..sweep.table import read_journal

        if not (out / "sweep.toml").exists():  # stopped before the sweep began: leave nothing
            folder.release(remove=True)
            print("softbody sweep: interrupted before the first point; nothing was written",
                  file=sys.stderr)
            return getattr(exc, "exit_code", 130)
        done = len(read_journal(out))
        print(f"softbody sweep: interrupted with {done} of {total} points done; finish with "
              f"softbody sweep --resume {shlex.quote(str(out))}", file=sys.stderr)
        return getattr(exc, "exit_code", 130)
    except SceneError as exc:  # the journal is not this sweep's
        return _fail(str(exc))
    except executors.SchedulerUnreachable as exc:
        return _fail(f"--scheduler: cannot reach {scheduler!r} within "
                     f"{executors.SCHEDULER_TIMEOUT_SECONDS} s ({exc}); nothing was written")
    except executors.SweepAborted as exc:
        return _fail(f"{exc}; finished points are kept, finish with softbody sweep --resume "
                     f"{shlex.quote(str(out))}", 2)
    except OutputError as exc:  # a full disk: what was written before is whole
        kept = "" if not (out / "sweep.toml").exists() else (
            f"; free some space and finish with softbody sweep --resume {shlex.quote(str(out))}")
        return _fail(f"{exc}{kept}")
    except OSError as exc:  # the executor could not start (no process, no socket)
        return _fail(f"--executor {executor}: could not start ({exc.strerror or exc}); "
                     f"finished points are kept in {str(out / 'runs.jsonl')!r}")
    finally:
        folder.release()
    names = ", ".join(f.name for f in result["files"])
    plural = "s" if result["points"] != 1 else ""
    print(f"softbody sweep: {result['points']} point{plural} ({result['ran']} run now, "
          f"{result['diverged']} diverged, {result['failed']} failed) in "
          f"{result['wall_seconds']:.1f} s; wrote {names}, sweep.toml into {out}/")
    return 0


def _say_estimate(points, workers, executor, scheduler) -> None:
    """Say the preflight's time estimate on stderr where the sweep will take long, as simulate does."""
    from ..core.preflight import LONG_RUN_SECONDS, format_seconds
    from ..sweep.executors import default_workers

    seconds = sum(p.seconds for p in points)
    if executor == "dask" and scheduler:
        share = "on one worker (the cluster divides it by its workers)"
    else:
        count = max(1, min(workers or default_workers(), len(points)))
        seconds /= count
        share = f"on {count} worker{'s' if count != 1 else ''}"
    if seconds > LONG_RUN_SECONDS:
        print(f"softbody sweep: estimate: {len(points)} points, about {format_seconds(seconds)} of "
              f"stepping {share} (stop with Ctrl+C; finish later with --resume)", file=sys.stderr)


def _out_problem(path: Path):
    """--out's problems that need no lock: a file, a missing parent, a folder already used."""
    if str(path) == "":
        return "--out: must be a folder name (got an empty path)"
    if path.exists() and not path.is_dir():
        return f"--out: {str(path)!r} exists and is not a directory"
    if not path.exists() and not path.parent.is_dir():
        return f"--out: parent directory {str(path.parent)!r} does not exist"
    return None
