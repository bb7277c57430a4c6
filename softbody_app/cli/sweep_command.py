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
                    "sweep.toml and a heat map (two keys) or line plot (one) into --out.")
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


def _check_out(path: Path):
    if path.exists() and not path.is_dir():
        return f"--out: {str(path)!r} exists and is not a directory"
    if path.is_dir() and any(path.iterdir()):
        hint = "; finish it with --resume" if (path / "sweep.toml").exists() else ""
        return f"--out: {str(path)!r} is not empty (give a new folder{hint})"
    if not path.parent.exists():
        return f"--out: parent directory {str(path.parent)!r} does not exist"
    return None


def run(args) -> int:
    from ..sweep import executors
    from ..sweep.grid import build_points, grid_size, parse_vary
    from ..sweep.manifest import read_manifest
    from ..sweep.progress import SweepProgress
    from ..sweep.runner import Sweep, run_sweep

    if args.workers is not None and args.workers < 1:
        return _fail(f"--workers: must be an integer >= 1 (got {args.workers})")
    if args.resume:
        given = _scene_flags_given(args) + (["--out"] if args.out else [])
        if given:
            return _fail(f"--resume: takes the scene and grid from its sweep.toml, not {given[0]}")
        out = Path(args.resume)
        try:
            saved = read_manifest(out)
        except SceneError as exc:
            return _fail(str(exc))
        sweep = Sweep(saved["scene"], saved["parameters"], saved["command"], saved["argv"])
        options = saved["options"]
    else:
        if not args.vary:
            return _fail("--vary: give at least one KEY=VALUES (e.g. --vary dt=0.001,0.002)")
        if not args.out:
            return _fail("--out: give the output folder (or --resume DIR)")
        out = Path(args.out)
        problem = _check_out(out)
        if problem:
            return _fail(problem)
        try:
            scene = scene_from_args(args)
            parameters = [parse_vary(text) for text in args.vary]
            build_points(scene, parameters)  # every point validated before anything runs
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

    total = grid_size(sweep.parameters)

    def progress(total_points, already):
        return SweepProgress(total_points, already, enabled=not args.no_progress)

    try:
        result = run_sweep(sweep, out, executor=executor, workers=workers, scheduler=scheduler,
                           metric=metric, resume=bool(args.resume), progress=progress)
    except KeyboardInterrupt as exc:  # SIGINT, or SIGTERM as cli.stop.Interrupted
        from ..sweep.table import read_journal

        done = len(read_journal(out))
        print(f"softbody sweep: interrupted with {done} of {total} points done; finish with "
              f"softbody sweep --resume {shlex.quote(str(out))}", file=sys.stderr)
        return getattr(exc, "exit_code", 130)
    except executors.SweepAborted as exc:
        return _fail(f"{exc}; finished points are kept, finish with softbody sweep --resume "
                     f"{shlex.quote(str(out))}", 2)
    except OSError as exc:
        if executor == "dask" and scheduler:
            return _fail(f"--scheduler: cannot reach {scheduler!r} ({exc})", 2)
        raise
    names = ", ".join(f.name for f in result["files"])
    print(f"softbody sweep: {result['points']} points ({result['ran']} run now, "
          f"{result['diverged']} diverged, {result['failed']} failed) in "
          f"{result['wall_seconds']:.1f} s; wrote {names}, sweep.toml into {out}/")
    return 0
