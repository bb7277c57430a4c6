"""``softbody``: one console script with subcommands simulate, render, gui and bench."""
from __future__ import annotations

import sys  # only: main installs its signal handlers before anything heavier is imported

# subcommand -> module under softbody_app.cli with add_parser(subparsers) and run(args) -> int
SUBCOMMANDS = {
    "simulate": "simulate_command",
    "render": "render_command",
    "gui": "gui_command",
    "bench": "bench_command",
    "sweep": "sweep_command",
}


def build_parser() -> "argparse.ArgumentParser":
    import argparse
    import importlib

    class _Parser(argparse.ArgumentParser):
        def error(self, message):  # one line and exit code 2, never a traceback
            self.exit(2, f"{self.prog}: error: {message}\n")

    parser = _Parser(prog="softbody", description="Soft-body jelly cube simulator.")
    from softbody_app import __version__
    parser.add_argument("--version", action="version", version=f"softbody {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, module in SUBCOMMANDS.items():
        try:
            mod = importlib.import_module(f"softbody_app.cli.{module}")
        except ModuleNotFoundError as exc:
            if exc.name != f"softbody_app.cli.{module}":
                raise
            continue  # that subcommand is not built yet
        mod.add_parser(sub)
    return parser


def main(argv=None) -> int:
    from .startup import own_stop_signals, restore

    starting = own_stop_signals()  # first: a signal during the imports below is one line and 130/143
    try:
        from .streams import GuardedStreams

        with GuardedStreams() as streams:
            try:
                code = _run(argv)
            except SystemExit as exc:  # argparse: --help, --version, a usage error
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
            problem = streams.output_problem()
            if problem:  # the run finished, but what it printed did not arrive
                words = sys.argv[1:] if argv is None else argv
                command = next((f" {w}" for w in words if w in SUBCOMMANDS), "")
                print(f"softbody{command}: {problem}", file=sys.stderr)
                code = code or 2
        return code
    finally:
        restore(starting)


def _run(argv) -> int:
    from .stop import Interrupted, StopSignals
    from .. import meshes  # noqa: F401  installs the mesh-body reader (pyvista only when reading)

    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the exact command, for sweep.toml
    # SIGINT/SIGTERM: exit 130/143 with one line; a command's long loop defers them to stop
    # cleanly between steps or frames and keep what it has made (cli/stop.py)
    with StopSignals() as stops:
        args.stops = stops
        try:
            return int(args.run(args) or 0)
        except Interrupted as exc:
            # outputs are renamed into place only when whole: none is left half-written
            print(f"softbody {args.command}: interrupted by {exc} before it finished", file=sys.stderr)
            return exc.exit_code
        except KeyboardInterrupt:
            print(f"softbody {args.command}: interrupted", file=sys.stderr)
            return 130
        except OSError as exc:
            if stops.requested:
                return _stopped(args, stops)
            # a file or folder the command could not use, found only while it worked
            print(f"softbody {args.command}: {io_problem(exc)}", file=sys.stderr)
            return 2
        except Exception:
            # a signal raised inside a C callback (numba compiling) is swallowed there and
            # breaks that library instead; what failed after a stop request is the stop
            if not stops.requested:
                raise
            return _stopped(args, stops)


def _stopped(args, stops) -> int:
    print(f"softbody {args.command}: interrupted by {stops.name} before it finished", file=sys.stderr)
    return stops.exit_code


def io_problem(exc: OSError) -> str:
    """One line for an I/O error: the path(s) it names and the system's reason."""
    reason = " ".join((str(exc.strerror or exc).strip().splitlines() or [""])[0].split())
    paths = [repr(str(p)) for p in (exc.filename, getattr(exc, "filename2", None)) if p is not None]
    return f"cannot use {' -> '.join(paths)}: {reason}" if paths else f"I/O error: {reason}"
