"""Clean stops on Ctrl+C (SIGINT) and SIGTERM: exit 130 / 143, no traceback, outputs kept.

While a command sets up, a signal raises ``Interrupted`` at once (nothing is written yet, so
nothing is lost).  Around its long loop a command calls ``stops.deferred()``: a signal then only
records itself, the loop sees ``stops.requested`` between steps or frames, finishes its
outputs and returns ``stops.exit_code``.  A second signal while deferred raises at once, for
a user who does not want to wait; the outputs are written atomically (``softbody_app.fileio``),
so even that leaves no half-written file.
"""
from __future__ import annotations

import contextlib
import signal
import sys
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """A stop signal arrived; not an ``Exception``, so ``except Exception`` does not swallow
    it, and a ``KeyboardInterrupt`` so that code stopping on Ctrl+C (the sweep) stops on it."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class StopSignals:
    """Context manager that owns SIGINT and SIGTERM for a command (main thread only)."""

    def __init__(self):
        self.signum: int | None = None
        self._deferring = False
        self._previous = {}

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            for sig in SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
            self._previous_unraisable = sys.unraisablehook
            sys.unraisablehook = self._unraisable
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        if self._previous:
            sys.unraisablehook = self._previous_unraisable
        self._previous.clear()

    def _unraisable(self, unraisable) -> None:
        """Python cannot raise ``Interrupted`` out of a C callback (it prints it and goes on):
        say nothing, since ``main`` reports the stop once the command ends."""
        if not isinstance(unraisable.exc_value, Interrupted):
            self._previous_unraisable(unraisable)

    def _handle(self, signum, frame) -> None:
        already = self.signum is not None
        if not already:
            self.signum = signum
        if not self._deferring or already:
            raise Interrupted(signum)

    @contextlib.contextmanager
    def deferred(self):
        """Within the block a (first) signal only sets ``requested``."""
        self._deferring = True
        try:
            if self.signum is not None:  # it came in before the block: stop now
                raise Interrupted(self.signum)
            yield self
        finally:
            self._deferring = False

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def exit_code(self) -> int:
        return 128 + (self.signum or signal.SIGINT)

    @property
    def name(self) -> str:
        return signal.Signals(self.signum or signal.SIGINT).name


class NoStops:
    """The stand-in when a command runs without ``main`` (a library caller, a test)."""

    signum = None
    requested = False
    exit_code = 130
    name = "SIGINT"

    @contextlib.contextmanager
    def deferred(self):
        yield self
