"""A one-line text progress bar on stderr: what runs now, how far along, elapsed time."""
from __future__ import annotations

import os
import sys
import time


class Progress:
    def __init__(self, total: int, stream=None, width: int = 28, enabled: bool = True):
        self.total = max(1, int(total))
        self.done = 0
        self.stream = stream or sys.stderr
        self.width = width
        self.enabled = enabled
        self.start = time.perf_counter()
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.max_load = 0.0  #: largest 1-min load average seen: was the machine shared?

    def _sample_load(self):
        try:
            self.max_load = max(self.max_load, os.getloadavg()[0])
        except OSError:
            pass

    def add_total(self, extra: int):
        self.total += int(extra)

    def _line(self, label: str) -> str:
        frac = min(1.0, self.done / self.total)
        filled = int(round(frac * self.width))
        elapsed = time.perf_counter() - self.start
        return (f"[{'#' * filled}{'.' * (self.width - filled)}] {self.done}/{self.total} "
                f"{elapsed:6.0f} s  {label}")

    def show(self, label: str):
        """Say what starts now (does not count it)."""
        self._sample_load()
        if not self.enabled:
            return
        line = self._line(label)
        if self.tty:
            self.stream.write("\r" + line[:160].ljust(160))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def advance(self, label: str = ""):
        self.done += 1
        if label:
            self.show(label)

    def close(self):
        self.done = self.total
        self.show("done")
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()
