"""Output files that are never left half-written: write to a temporary file, rename when complete.

Every file the program writes (trajectories, videos, stills, scene TOML, bench results) goes
through ``atomic_path``: the writer fills a temporary file in the same folder, and only a
complete file is renamed over the destination (``os.replace`` is atomic on one file system).
A failed, diverged or interrupted run therefore leaves either the old file untouched or the
new one whole, never a truncated mix.  Standard library only, so the core's neighbours
(render, gui, bench, cli) can all import it without breaking the layer rule.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

#: the temporary file's name: hidden, and ending in the destination's own suffix, so that
#: writers that choose a format by suffix (ffmpeg, PIL, numpy's .npz) still choose right
TEMP_PREFIX = "."
TEMP_MARK = ".part"


def _temp_name(path: Path) -> str:
    fd, name = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".",
                                prefix=f"{TEMP_PREFIX}{path.stem}.", suffix=f"{TEMP_MARK}{path.suffix}")
    os.close(fd)
    return name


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
        if not self.done:
            # mkstemp makes the file private (0600); give it the mode a plain open() would
            os.chmod(self.temp, 0o666 & ~_umask())
            os.replace(self.temp, self.path)
            self.done = True

    def discard(self) -> None:
        if not self.done:
            self.done = True
            with contextlib.suppress(OSError):
                os.unlink(self.temp)


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block completes.

    If the block raises (or is interrupted), the temporary file is removed and ``path`` is
    left as it was.  The yielded path keeps ``path``'s suffix.
    """
    target = AtomicFile(path)
    try:
        yield target.temp
        target.commit()
    except BaseException:
        target.discard()
        raise


def write_text_atomic(path, text: str, encoding: str = "utf-8") -> None:
    """``Path(path).write_text(text)``, complete or not at all."""
    with atomic_path(path) as temp:
        Path(temp).write_text(text, encoding=encoding)


def write_bytes_atomic(path, data: bytes) -> None:
    with atomic_path(path) as temp:
        Path(temp).write_bytes(data)
