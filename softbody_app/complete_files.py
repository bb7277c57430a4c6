"""Tell a finished output file from a truncated one, by its format's own end markers.

Encoders do not always say when they fail: ffmpeg reports a full disk on its own stderr and
imageio-ffmpeg does not check its exit status, so a "successful" MP4 can lack the ``moov`` box
that indexes its frames and will not play.  ``incomplete`` reads only a file's framing (box
headers, the last bytes, a zip's central directory), never its payload, so it costs next to
nothing beside the writing.  Standard library only, like ``fileio``.
"""
from __future__ import annotations

import os
import struct
import zipfile

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: the IEND chunk that closes every PNG: length 0, type, CRC
PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"
GIF_TRAILER = b"\x3b"


def _mp4_problem(path) -> str | None:
    """The top-level boxes must tile the file exactly and include ``moov`` (the frame index)."""
    size = os.path.getsize(path)
    boxes = set()
    with open(path, "rb") as f:
        offset = 0
        while offset < size:
            f.seek(offset)
            header = f.read(8)
            if len(header) < 8:
                return "it ends inside a box header"
            length, kind = struct.unpack(">I4s", header)
            if length == 1:  # a 64-bit size follows the type
                wide = f.read(8)
                if len(wide) < 8:
                    return "it ends inside a box header"
                length = struct.unpack(">Q", wide)[0]
            elif length == 0:  # the box runs to the end of the file
                length = size - offset
            if length < 8 or offset + length > size:
                return f"its {kind.decode('latin-1')!r} box is cut off"
            boxes.add(kind)
            offset += length
    if b"moov" not in boxes:
        return "it has no moov box (the encoder did not finish it)"
    return None


def _ends_with(path, head: bytes, tail: bytes, what: str) -> str | None:
    with open(path, "rb") as f:
        start = f.read(len(head))
        f.seek(max(0, os.path.getsize(path) - len(tail)))
        end = f.read()
    if not start.startswith(head):
        return f"it does not start as a {what}"
    if not end.endswith(tail):
        return f"it has no {what} end marker (the writer did not finish it)"
    return None


def _npz_problem(path) -> str | None:
    try:
        with zipfile.ZipFile(path) as archive:  # reads the central directory, written last
            archive.namelist()
    except (zipfile.BadZipFile, EOFError, ValueError):
        return "it has no complete zip directory (the writer did not finish it)"
    return None


CHECKS = {
    ".mp4": _mp4_problem,
    ".gif": lambda path: _ends_with(path, b"GIF8", GIF_TRAILER, "GIF"),
    ".png": lambda path: _ends_with(path, PNG_SIGNATURE, PNG_END, "PNG"),
    ".npz": _npz_problem,
}


def incomplete(path, suffix: str) -> str | None:
    """Why the file at ``path``, written as ``suffix`` (any case), is not whole, or None.

    Formats without a known end marker are taken as whole.
    """
    check = CHECKS.get(suffix.lower())
    if check is None:
        return None
    if os.path.getsize(path) == 0:
        return "it is empty"
    return check(path)
