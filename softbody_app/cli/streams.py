"""Standard output and error that never end a run with a traceback.

- A reader that goes away (``softbody simulate --json | head -c1``, or ``| true``) is not a
  failure of the run: the rest of the output is dropped quietly and the command's own exit code
  stands, so the files it writes are still written.
- Output that cannot be written (``> /dev/full``) is an I/O error: the run finishes, then one
  line on stderr names standard output and the reason, and the exit code is 2.
- Output for a closed stdout (``>&-``) is an I/O error as well; a closed stderr (``2>&-``) is
  not, it only silences the messages.
- A closed descriptor (``2>&-``) is reopened on /dev/null before anything can open a file on
  it: otherwise the next file opened would become "stderr", and VTK's or ffmpeg's messages would
  land inside the user's output.
"""
from __future__ import annotations

import contextlib
import errno
import os
import sys


def _reopen_closed_descriptors() -> None:
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_RDWR)  # the lowest free number: this one, if none below is free
            if null != fd:
                os.dup2(null, fd)
                os.close(null)


def _to_devnull(stream) -> None:
    """Point the descriptor under ``stream`` at /dev/null, so buffered text flushes harmlessly."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, stream.fileno())
        os.close(null)


class GuardedStream:
    """A text stream whose write and flush failures are recorded instead of raised."""

    def __init__(self, stream, closed: bool = False):
        self._stream = stream if not closed else open(os.devnull, "w")
        self.broken_pipe = False
        self.error: OSError | None = None
        self.name = "closed" if closed else _descriptor_name(stream)
        self._closed = closed  # closed before Python started (``>&-``): writing is an error

    def _failed(self, exc: OSError) -> None:
        if isinstance(exc, BrokenPipeError):
            self.broken_pipe = True
        elif self.error is None:
            self.error = exc
        _to_devnull(self._stream)

    def write(self, text):
        if self.broken_pipe or self.error is not None:
            return len(text)
        if self._closed and text:
            self.error = OSError(errno.EBADF, os.strerror(errno.EBADF))
            return len(text)
        try:
            return self._stream.write(text)
        except OSError as exc:
            self._failed(exc)
            return len(text)

    def flush(self):
        try:
            self._stream.flush()
        except OSError as exc:
            self._failed(exc)

    def __getattr__(self, name):  # isatty, fileno, encoding, buffer ... of the real stream
        return getattr(self._stream, name)


def _descriptor_name(stream) -> str:
    with contextlib.suppress(OSError, ValueError, AttributeError):
        return os.readlink(f"/proc/self/fd/{stream.fileno()}")
    return "standard output"


class GuardedStreams:
    """Context manager: ``sys.stdout`` and ``sys.stderr`` guarded for one command."""

    def __enter__(self) -> "GuardedStreams":
        _reopen_closed_descriptors()
        self._saved = sys.stdout, sys.stderr
        # Python sets a stream closed at start-up to None, and print() to None writes nothing:
        # text meant for a closed stdout is an error, for a closed stderr it is let go
        self.stdout = GuardedStream(sys.stdout, closed=sys.stdout is None)
        self.stderr = GuardedStream(sys.stderr, closed=False) if sys.stderr is not None else \
            GuardedStream(open(os.devnull, "w"))
        sys.stdout, sys.stderr = self.stdout, self.stderr
        return self

    def __exit__(self, *exc) -> None:
        self.stdout.flush()
        self.stderr.flush()
        sys.stdout, sys.stderr = self._saved

    def output_problem(self) -> str | None:
        """One line if standard output could not be written (a closed pipe does not count)."""
        self.stdout.flush()
        error = self.stdout.error
        if error is None:
            return None
        return (f"writing standard output ({self.stdout.name}) failed: "
                f"{error.strerror or error}; the rest of the output was dropped")
