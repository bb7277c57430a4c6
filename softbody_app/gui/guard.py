"""Slots that never abort the app: an exception is caught, logged and shown to the user."""
from __future__ import annotations

import functools
import sys
import traceback


def guarded(method):
    """Wrap a window/panel method used as a Qt slot.

    The object (or its ``window()``) must have ``show_error(title, message)``; the
    traceback goes to stderr for bug reports, the one-line message to the user.
    """

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - a slot must never take the app down
            traceback.print_exc(file=sys.stderr)
            target = self if hasattr(self, "show_error") else self.window()
            target.show_error(f"{method.__name__.strip('_').replace('_', ' ')} failed", str(exc) or
                              type(exc).__name__)
            return None

    return wrapper
