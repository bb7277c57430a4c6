"""Reading a small input file safely: a regular file only, with a size cap, decoded and parsed.

Every loader of user files (scene TOML, interaction scripts, mesh files) goes through here, so
a FIFO cannot hang a command, ``/dev/zero`` cannot eat memory, a directory, a binary or UTF-16
file or a TOML nested thousands deep is one ``SceneError`` line naming the file.
"""
from __future__ import annotations

import os
import stat
from pathlib import Path

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from .errors import SceneError


def _size_text(count: int) -> str:
    return f"{count // 2 ** 20} MiB" if count >= 2 ** 20 else f"{count} bytes"


def check_regular_file(path, what: str, max_bytes: int, allowed: str) -> int:
    """The size (bytes) of ``path`` if it is a regular file of at most ``max_bytes``, else
    ``SceneError`` "<what> <path>: <problem>; allowed: <allowed>".  For readers that open the
    file themselves (mesh files, read by VTK)."""
    path = Path(path)
    try:
        info = os.stat(path)
    except OSError as exc:
        raise SceneError(f"{what} {path}: cannot be read ({exc.strerror or exc}); allowed: {allowed}") from None
    return _checked_size(path, info, what, max_bytes, allowed)


def _checked_size(path, info, what, max_bytes, allowed) -> int:
    if stat.S_ISDIR(info.st_mode):
        raise SceneError(f"{what} {path}: is a directory; allowed: {allowed}")
    if not stat.S_ISREG(info.st_mode):
        # a FIFO would block the read, /dev/zero would never end
        raise SceneError(f"{what} {path}: not a regular file (a device, pipe or socket); allowed: {allowed}")
    if info.st_size > max_bytes:
        raise SceneError(f"{what} {path}: {info.st_size} bytes is too large; allowed: {allowed} "
                         f"of at most {_size_text(max_bytes)}")
    return info.st_size


def read_text(path, what: str, max_bytes: int, allowed: str) -> str:
    """The UTF-8 text of the regular file ``path`` (at most ``max_bytes``), or ``SceneError``.

    The file is opened without blocking and checked on the open descriptor, so a path that is
    swapped for a FIFO after a check cannot hang the read; at most ``max_bytes + 1`` bytes are
    read, so a file that grows meanwhile cannot exhaust memory either."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        if os.path.isdir(path):
            raise SceneError(f"{what} {path}: is a directory; allowed: {allowed}") from None
        raise SceneError(f"{what} {path}: cannot be read ({exc.strerror or exc}); allowed: {allowed}") from None
    try:
        _checked_size(path, os.fstat(fd), what, max_bytes, allowed)
        chunks, total = [], 0
        while total <= max_bytes:
            chunk = os.read(fd, max_bytes + 1 - total)
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
    except OSError as exc:
        raise SceneError(f"{what} {path}: cannot be read ({exc.strerror or exc}); allowed: {allowed}") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > max_bytes:
        raise SceneError(f"{what} {path}: more than {_size_text(max_bytes)} is too large; "
                         f"allowed: {allowed} of at most {_size_text(max_bytes)}")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:  # a binary or differently encoded (UTF-16) file
        raise SceneError(f"{what} {path}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at "
                         f"offset {exc.start}); allowed: {allowed} in UTF-8") from None
    if "\x00" in text:
        raise SceneError(f"{what} {path}: a NUL byte at offset {data.index(0)} (a binary file?); "
                         f"allowed: {allowed} in UTF-8")
    return text


def read_toml(path, what: str, max_bytes: int, allowed: str = "a TOML text file") -> dict:
    """The parsed TOML of a small regular text file, or ``SceneError`` naming the file."""
    text = read_text(path, what, max_bytes, allowed)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{what} {path}: not valid TOML ({exc})") from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise SceneError(f"{what} {path}: arrays or tables nested too deeply to read; "
                         f"allowed: {allowed} with values nested a few levels") from None
