"""``softbody bench``: work-precision diagrams, stability limits and scaling, with SciPy alongside."""
from __future__ import annotations

import shlex
import sys
from pathlib import Path

from ..fileio import writable_problem, write_text_atomic
from .failure import fail

SECTION_NAMES = ("work-precision", "contact", "stability", "scaling", "perf", "sweep", "bodies", "peers",
                 "threads")


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "bench", help="measure error against cost, stability limits, scaling and per-step cost",
        description="Work-precision diagrams against scipy.integrate.solve_ivp, stable dt by "
                    "bisection against the predicted limit, ms per step against body size, and the "
                    "per-step cost of every integrator on the default scene (perf), a "
                    "36-point sweep on every core against one after another (sweep), bodies "
                    "in contact against one body for every integrator (bodies), and NVIDIA Newton and Warp on "
                    "our lattice (peers, needs pip install '.[peers]'). "
                    "Writes report.md, perf.md, sweep.md, PNG plots and CSVs into --out.")
    parser.add_argument("--quick", action="store_true",
                        help="fewer points, smaller bodies, shorter runs (about 5 minutes)")
    parser.add_argument("--only", metavar="SECTIONS",
                        help=f"comma list of sections to run: {', '.join(SECTION_NAMES)} (default all)")
    parser.add_argument("--out", metavar="DIR", default="bench-results",
                        help="output folder (default ./bench-results)")
    parser.add_argument("--cache", metavar="DIR", default=None,
                        help="reference-solution cache (default ~/.cache/softbody_app/bench)")
    parser.add_argument("--no-progress", action="store_true", help="do not show the progress bar")
    parser.add_argument("--threads", type=int, default=None, metavar="N",
                        help="threads of the threads section's parallel runs (default every core); "
                             "the other sections run on one thread")
    parser.set_defaults(run=run)
    return parser


def _fail(message: str, code: int = 2) -> int:
    return fail("bench", message, code)


def run(args) -> int:
    sections = SECTION_NAMES
    if args.only is not None:
        sections = tuple(s.strip() for s in args.only.split(",") if s.strip())
        bad = [s for s in sections if s not in SECTION_NAMES]
        if bad or not sections:
            return _fail(f"--only: must be a comma list of {', '.join(SECTION_NAMES)} "
                         f"(got {args.only!r})")
    from ..core import parallel

    if args.threads is not None:
        try:
            parallel.check_threads(args.threads, "--threads")
        except ValueError as exc:
            return _fail(str(exc))
    parallel.set_default_threads(1)  # every section measures one thread unless it says otherwise
    try:
        return _measure(args, sections)
    finally:  # a library caller's later simulations get every core again
        parallel.set_default_threads(None)


def _measure(args, sections) -> int:
    """Check the output folders, then run the sections ``args`` names."""
    if args.out == "":
        return _fail("--out: must be a folder name (got an empty path)")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return _fail(f"--out: {args.out!r} exists and is not a directory")
    if not out.parent.exists():
        return _fail(f"--out: parent directory {str(out.parent)!r} does not exist")
    probe = out if out.is_dir() else out.parent
    problem = writable_problem("--out", probe / "report.md")
    if problem:  # checked before minutes of measuring, not after
        return _fail(problem.replace(repr(str(probe / "report.md")), repr(str(probe))))

    problem = _cache_problem(args.cache)
    if problem:  # the cache is written after the reference run, minutes in: check it now
        return _fail(problem)

    from ..bench.config import FULL, QUICK
    from ..bench.runner import run_bench

    timed = {name for name, _, _ in _TIMED_SECTIONS}
    bench_sections = [s for s in sections if s not in timed]
    if bench_sections:
        config = (QUICK if args.quick else FULL).only(bench_sections)
        command = "softbody bench " + " ".join(shlex.quote(a) for a in _argv_of(args))
        results = run_bench(config, out, cache_dir=args.cache, show_progress=not args.no_progress,
                            command=command.strip())
        print(f"wrote {results['report']} and its plots and CSVs into {out}/ "
              f"({results['wall_seconds'] / 60:.1f} min)")
    for section, what, filename in _TIMED_SECTIONS:
        if section not in sections:
            continue
        skipped = _peers_skipped() if section == "peers" else None
        if skipped:
            print(skipped)  # an optional extra: its absence is no failure
            continue
        out.mkdir(parents=True, exist_ok=True)
        if not args.no_progress:
            print(f"softbody bench: {what} ({section}) ...", file=sys.stderr)
        text = _run_timed_section(section, args.quick, args.threads)
        write_text_atomic(out / filename, text)
        print(text)
        print(f"wrote {out / filename}")
    return 0


def _cache_problem(cache):
    """A one-line message if the reference cache folder cannot be made or written, else None.

    The folder is not created here: its nearest existing ancestor is probed (a temporary
    file made and removed), so a refused run leaves nothing behind.
    """
    if cache is None:
        return None
    if cache == "":
        return "--cache: must be a folder name (got an empty path)"
    path = Path(cache)
    if path.exists() and not path.is_dir():
        return f"--cache: {cache!r} exists and is not a directory"
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        return f"--cache: {str(probe)!r} is not a directory, so {cache!r} cannot be made in it"
    problem = writable_problem("--cache", probe / "reference.npz")
    if problem:
        return problem.replace(repr(str(probe / "reference.npz")), repr(cache))
    return None


# sections that time this machine and write one Markdown table each (not the cached bench runs)
_TIMED_SECTIONS = (
    ("perf", "timing every integrator on the default scene", "perf.md"),
    ("sweep", "a 36-point sweep on every core against one after another", "sweep.md"),
    ("bodies", "timing bodies in contact against one body, every integrator", "bodies.md"),
    ("peers", "our steps against NVIDIA Newton and Warp on the same lattice", "peers.md"),
    ("threads", "timing steps on one thread against every thread", "threads.md"),
)


def _peers_skipped() -> str | None:
    """The one line to print instead of the peers section when its extra is not installed."""
    from ..bench.peers import SKIP_LINE, missing_extra

    return SKIP_LINE if missing_extra() else None


def _run_timed_section(section: str, quick: bool, threads: int | None = None) -> str:
    if section == "threads":
        from ..bench.threads import format_threads, run_threads

        return format_threads(run_threads(quick=quick, threads=threads))
    if section == "perf":
        from ..bench.perf import format_perf, run_perf

        return format_perf(run_perf(quick=quick))
    if section == "bodies":
        from ..bench.body_contact import format_body_contact_bench, run_body_contact_bench

        return format_body_contact_bench(run_body_contact_bench(quick=quick))
    if section == "peers":
        from ..bench.peers import format_peers, run_peers

        return format_peers(run_peers(quick=quick))
    from ..bench.sweep_bench import format_sweep_bench, run_sweep_bench

    return format_sweep_bench(run_sweep_bench(quick=quick))


def _argv_of(args) -> list[str]:
    argv = []
    if args.quick:
        argv.append("--quick")
    if args.only:
        argv += ["--only", args.only]
    argv += ["--out", args.out]
    if args.cache:
        argv += ["--cache", args.cache]
    if args.threads is not None:
        argv += ["--threads", str(args.threads)]
    return argv
