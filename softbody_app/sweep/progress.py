"""The sweep's progress bar on stderr: points done, diverged and failed, elapsed and time left."""
from __future__ import annotations

import sys
import time


class SweepProgress:
    #: without a terminal, a line at most this often (s), so a log of a long sweep stays short
    LOG_EVERY = 10.0

    def __init__(self, total: int, already: int = 0, stream=None, enabled: bool = True, width: int = 24,
                 clock=time.perf_counter):
        self.total = total
        self.done = already
        self.already = already  #: finished before this run (--resume): not in the rate
        self.diverged = 0
        self.failed = 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.width = width
        self.clock = clock
        self.start = clock()
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last_log = -float("inf")

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        filled = int(round(frac * self.width))
        elapsed = self.clock() - self.start
        ran = self.done - self.already
        if self.done >= self.total:
            left = "done"
        elif ran:
            left = f"about {_duration(elapsed / ran * (self.total - self.done))} left"
        else:
            left = "time left: after the first point"
        return (f"[{'#' * filled}{'.' * (self.width - filled)}] {self.done}/{self.total} points, "
                f"{self.diverged} diverged, {self.failed} failed, {_duration(elapsed)} elapsed, {left}")

    def record(self, record: dict) -> None:
        self.done += 1
        self.diverged += record.get("status") == "diverged"
        self.failed += record.get("status") == "error"
        self.show()

    def show(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = self.clock()
        if self.tty:
            self.stream.write("\r" + self.line().ljust(110))
        elif force or self.done >= self.total or now - self._last_log >= self.LOG_EVERY:
            self.stream.write(self.line() + "\n")
            self._last_log = now
        else:
            return
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _duration(seconds: float) -> str:
    seconds = max(0.0, seconds)
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"
