"""The first thing ``softbody`` does, before its heavy imports: own SIGINT and SIGTERM.

Importing numpy, scipy, numba and the subcommands takes a good part of a second.  A signal in
that time would otherwise end in a KeyboardInterrupt traceback (SIGINT) or a bare death by
signal (SIGTERM, seen as exit -15).  Nothing has been written yet, so the handler here leaves at
once with one line and 130 / 143; ``cli.stop.StopSignals`` takes over when a command starts.
"""
from __future__ import annotations

import contextlib
import os
import signal

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _stop_while_starting(signum, frame) -> None:
    with contextlib.suppress(OSError):  # stderr may be closed or full: the exit code still says it
        os.write(2, f"softbody: interrupted by {signal.Signals(signum).name} while starting\n".encode())
    os._exit(128 + signum)  # no Python unwinding: a half-done import cannot print a traceback


def own_stop_signals() -> dict:
    """Install the start-up handlers; returns the previous ones for ``restore`` (empty off
    the main thread, where Python does not allow handlers)."""
    previous = {}
    with contextlib.suppress(ValueError):  # not the main thread
        for sig in SIGNALS:
            previous[sig] = signal.signal(sig, _stop_while_starting)
    return previous


def restore(previous: dict) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)
