"""Output files that are never left half-written: write to a temporary file, rename when complete.

Every file the program writes (trajectories, videos, stills, scene TOML, bench results) goes
through ``atomic_path``: the writer fills a temporary file in the same folder, and only a
complete file is renamed over the destination (``os.replace`` is atomic on one file system).
Before the rename the temporary is flushed to the disk (``fsync``: a full disk can surface only
there) and checked by its format's end markers (``complete_files``: an encoder may fail without
saying so).  A failed, diverged or interrupted run therefore leaves either the old file
untouched or the new one whole, never a truncated mix.  Standard library only, so the core's
neighbours (render, gui, bench, cli) can all import it without breaking the layer rule.
"""
from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from pathlib import Path

from .complete_files import incomplete

#: the temporary file's name: hidden, and ending in the destination's suffix in lower case, so
#: that writers that choose a format by a case-sensitive suffix (numpy appends ".npz" to any
#: other name, pyvista refuses ".GIF" and ".PNG") write the right format to the right file
TEMP_PREFIX = "."
TEMP_MARK = ".part"


class IncompleteOutput(OSError):
    """The writer returned, but the file it left is not whole (or could not be flushed)."""

    def __init__(self, path, reason: str):
        super().__init__(errno.EIO, reason, str(path))


def _temp_name(path: Path) -> str:
    fd, name = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".",
                                prefix=f"{TEMP_PREFIX}{path.stem}.",
                                suffix=f"{TEMP_MARK}{path.suffix.lower()}")
    os.close(fd)
    return name


def _flush_to_disk(path) -> None:
    """fsync ``path``: on file systems that allocate late, a full disk is reported only here."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _disk_full(folder) -> bool:
    with contextlib.suppress(OSError):
        stats = os.statvfs(folder)
        return stats.f_bavail * stats.f_frsize < 1 << 20
    return False


def failure_message(flag: str, path, exc: BaseException) -> str:
    """One line for a failed write of ``path`` (given as ``flag``): the path, why, what is left.

    Called after the temporary was discarded, so a file at ``path`` now is the one from before.
    """
    reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    # the first line: imageio-ffmpeg appends the whole ffmpeg command line to its message
    reason = " ".join((str(reason).strip().splitlines() or [""])[0].split()).rstrip(".")
    other = getattr(exc, "filename", None)  # e.g. the encoder's program, not the output
    if other is not None and not isinstance(exc, IncompleteOutput) and \
            os.path.basename(str(other)) != Path(path).name and TEMP_MARK not in str(other):
        reason += f": {str(other)!r}"
    if isinstance(exc, IncompleteOutput):
        reason = f"the file came out incomplete: {reason}"
        if _disk_full(Path(path).parent if str(Path(path).parent) else "."):
            reason += "; the disk is full"
    left = "the file there before is untouched" if os.path.lexists(path) else "nothing was written"
    return f"{flag}: writing {str(path)!r} failed: {reason}; {left}"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def writable_problem(flag: str, path, suffixes=None) -> str | None:
    """A one-line message if ``path`` cannot be written (as one of ``suffixes``), else None.

    Really creates (and removes) a temporary file in the destination folder: permission bits
    say yes to root even on read-only or virtual file systems such as /proc.  The destination
    itself is not touched.
    """
    text = str(path)
    if text == "":
        allowed = f"a file name ending in {' or '.join(suffixes)}" if suffixes else "a file name"
        return f"{flag}: must be {allowed} (got an empty path)"
    path = Path(path)
    if suffixes is not None and path.suffix.lower() not in suffixes:
        return f"{flag}: must be a file ending in {' or '.join(suffixes)} (got {text!r})"
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        return f"{flag}: {text!r} is a directory (allowed: a file path)"
    if not parent.is_dir():
        return f"{flag}: directory {str(parent)!r} does not exist"
    if path.exists() and not path.is_file():  # a device or pipe is not replaced by a rename
        return f"{flag}: {text!r} exists and is not a regular file (allowed: a file path)"
    try:
        os.unlink(_temp_name(path))
    except OSError as exc:
        return f"{flag}: cannot write to {text!r} ({exc.strerror or exc})"
    return None


class AtomicFile:
    """A temporary file beside ``path`` for writers that open and close it themselves.

    ``temp`` is the path to write; ``commit()`` renames it onto ``path``, ``discard()`` removes
    it.  Either may be called more than once; whichever comes first wins.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.temp = _temp_name(self.path)
        self.done = False

    def commit(self) -> None:
        """Flush, check and rename the temporary onto ``path``; on any failure remove it and
        raise ``OSError`` (``IncompleteOutput`` when the file is not whole), ``path`` untouched."""
        if self.done:
            return
        try:
            _flush_to_disk(self.temp)
            problem = incomplete(self.temp, self.path.suffix)
            if problem:
                raise IncompleteOutput(self.path, problem)
            # mkstemp makes the file private (0600); give it the mode a plain open() would
            os.chmod(self.temp, 0o666 & ~_umask())
            os.replace(self.temp, self.path)
        except BaseException as exc:
            self.discard()
            self.name_target(exc)
            raise
        self.done = True

    def name_target(self, exc: BaseException) -> None:
        """Make an error about the temporary name the destination, which is what the user knows."""
        if isinstance(exc, OSError) and exc.filename is not None and str(exc.filename) == self.temp:
            exc.filename = str(self.path)

    def discard(self) -> None:
        if not self.done:
            self.done = True
            with contextlib.suppress(OSError):
                os.unlink(self.temp)


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block completes.

    If the block raises (or is interrupted), the temporary file is removed and ``path`` is
    left as it was.  The yielded path ends in ``path``'s suffix, lower-cased.
    """
    target = AtomicFile(path)
    try:
        yield target.temp
        target.commit()
    except BaseException as exc:
        target.discard()
        target.name_target(exc)
        raise


def write_text_atomic(path, text: str, encoding: str = "utf-8") -> None:
    """``Path(path).write_text(text)``, complete or not at all."""
    with atomic_path(path) as temp:
        Path(temp).write_text(text, encoding=encoding)


def write_bytes_atomic(path, data: bytes) -> None:
    with atomic_path(path) as temp:
        Path(temp).write_bytes(data)
