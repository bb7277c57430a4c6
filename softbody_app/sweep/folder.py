"""A sweep's folder and its owner: one sweep (or resume) at a time holds an exclusive lock on it.

The lock is ``fcntl.flock`` on ``.sweep.lock`` inside the folder, held for the sweep's life and
released by the kernel when the process ends, however it ends: a killed sweep never leaves a
stale lock.  The folder is taken before anything is written into it, so a second sweep started
into the same ``--out`` is refused without touching a file; and a sweep that fails before its
first point (a scheduler that cannot be reached) removes what it created, so the retry finds
the folder as it was.
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import stat
from pathlib import Path

from ..core.errors import SceneError

LOCK = ".sweep.lock"


class FolderBusy(SceneError):
    """Another process holds the folder's lock."""


class SweepFolder:
    """The folder a sweep owns; ``take()`` or ``SceneError`` with a one-line message."""

    def __init__(self, path, flag: str):
        self.path = Path(path)
        self.flag = flag
        self.created = False
        self._fd = None
        self._made_lock = False
        self._before = None  #: the folder's names once locked: what a failed sweep leaves

    def take(self, new: bool) -> "SweepFolder":
        """Create (``new``: it must not exist or be empty) or open the folder, and lock it."""
        path, flag = self.path, self.flag
        text = repr(str(path))
        if str(path) == "":
            raise SceneError(f"{flag}: must be a folder name (got an empty path)")
        if path.exists() and not path.is_dir():
            raise SceneError(f"{flag}: {text} exists and is not a directory")
        if new and not path.exists():
            if not path.parent.is_dir():
                raise SceneError(f"{flag}: parent directory {str(path.parent)!r} does not exist")
            try:
                path.mkdir()
                self.created = True
            except FileExistsError:  # another sweep made it a moment ago: its lock decides
                pass
            except OSError as exc:
                raise SceneError(f"{flag}: cannot create {text} ({exc.strerror or exc})") from None
        lock = path / LOCK
        self._made_lock = not lock.exists()
        try:
            # O_NONBLOCK: a FIFO put in its place must not hang the sweep; it is no lock file
            self._fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW
                               | os.O_NONBLOCK, 0o644)
            if not stat.S_ISREG(os.fstat(self._fd).st_mode):
                raise OSError(errno.EEXIST, f"{LOCK} is not a regular file")
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._fd)
            self._fd = None
            raise FolderBusy(f"{flag}: {text} is in use by another softbody sweep (one sweep "
                             f"per folder; wait for it to finish or give another folder)") from None
        except OSError as exc:
            self.release(remove=True)
            raise SceneError(f"{flag}: cannot write to {text} ({exc.strerror or exc})") from None
        self._before = set(os.listdir(path))
        if new and self._before - {LOCK}:
            hint = "; finish it with --resume" if (path / "sweep.toml").exists() else ""
            self.release(remove=self._made_lock)
            raise SceneError(f"{flag}: {text} is not empty (give a new folder{hint})")
        return self

    def release(self, remove: bool = False) -> None:
        """Unlock; ``remove``: also delete what this sweep added (the folder if it made it)."""
        if remove and self._before is not None:
            added = set(os.listdir(self.path)) - self._before
            if self._made_lock:
                added.add(LOCK)
            for name in added:
                with contextlib.suppress(OSError):
                    os.unlink(self.path / name)
        if remove and self.created:
            with contextlib.suppress(OSError):
                self.path.rmdir()
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
