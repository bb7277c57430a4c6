"""The progress bar of ``simulate`` and ``render`` on stderr: work done, simulated time,
real-time factor and wall time left.

On a terminal it redraws one line (at most ten times a second, so that drawing costs nothing
next to the stepping); into a file or pipe, when asked for, it writes a line per tenth.
"""
from __future__ import annotations

import sys
import time

from ..core.preflight import format_seconds

#: seconds between redraws on a terminal
REDRAW = 0.1


def wanted(flag: bool | None, stream=None) -> bool:
    """Show progress? ``flag``: True (--progress), False (--no-progress), None: on a terminal."""
    if flag is not None:
        return flag
    stream = stream if stream is not None else sys.stderr
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


class Progress:
    """``update(done, sim_time)`` after each unit of work (a step or a frame)."""

    def __init__(self, total: int, unit: str = "steps", stream=None, enabled: bool = True):
        self.total = max(int(total), 1)
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        try:
            self.tty = self.stream.isatty()
        except (AttributeError, ValueError):
            self.tty = False
        self.start = time.perf_counter()
        self._last_draw = -1.0
        self._last_tenth = -1
        self._drawn = False

    def update(self, done: int, sim_time: float) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        final = done >= self.total
        if self.tty:
            if not final and now - self._last_draw < REDRAW:
                return
        else:
            tenth = done * 10 // self.total
            if tenth == self._last_tenth:
                return
            self._last_tenth = tenth
        self._last_draw = now
        self.stream.write(("\r" if self.tty else "") + self.line(done, sim_time, now - self.start)
                          + ("" if self.tty else "\n"))
        self.stream.flush()
        self._drawn = True
        if final:
            self.end_line()

    def __call__(self, done: int, total: int, sim_time: float) -> None:
        """The ``progress(done, total, sim_time)`` callback of ``VideoRecorder.record``."""
        self.total = max(int(total), 1)
        self.update(done, sim_time)

    def line(self, done: int, sim_time: float, elapsed: float) -> str:
        width = 24
        filled = min(width, int(width * done / self.total))
        left = elapsed / done * (self.total - done) if done else float("nan")
        rate = sim_time / elapsed if elapsed > 0 else float("nan")
        left_text = f"~{format_seconds(left)} left" if left == left else "estimating"
        return (f"[{'#' * filled}{'.' * (width - filled)}] {done}/{self.total} {self.unit}  "
                f"t={sim_time:.3f} s  {rate:.3g}x real time  {elapsed:.1f} s elapsed, {left_text}")

    def end_line(self) -> None:
        """Finish a terminal's redrawn line so the next message starts on its own."""
        if self.enabled and self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
