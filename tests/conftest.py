# ---- gui section (owned by the GUI; self-contained) --------------------------------------
# GUI tests (marker ``gui``) need a display: pytest-xvfb starts Xvfb when it is installed.
# Without one they skip on a desktop, but with the environment variable CI set a skip
# would hide a broken GUI, so the run fails instead (exit code 4, a usage error).
import os as _gui_os
import sys as _gui_sys

import pytest as _gui_pytest


def _gui_unavailable_reason():
    """Why GUI tests cannot run here, or None if they can."""
    if _gui_sys.platform.startswith("linux") and not (
            _gui_os.environ.get("DISPLAY") or _gui_os.environ.get("WAYLAND_DISPLAY")):
        return "no display: install Xvfb (pytest-xvfb starts it; see DEVELOPERS.md)"
    try:
        import PySide6  # noqa: F401
        import pytestqt  # noqa: F401
    except ImportError as exc:
        return f"GUI dependency missing: {exc.name}"
    return None


def pytest_collection_modifyitems(config, items):
    gui_items = [item for item in items if item.get_closest_marker("gui")]
    if not gui_items:
        return
    reason = _gui_unavailable_reason()
    if reason is None:
        return
    if _gui_os.environ.get("CI"):
        raise _gui_pytest.UsageError(
            f"CI is set and {len(gui_items)} GUI tests would skip ({reason}); "
            "install Xvfb and the xcb libraries listed in DEVELOPERS.md")
    for item in gui_items:
        item.add_marker(_gui_pytest.mark.skip(reason=reason))
# ---- end of gui section --------------------------------------------------------------------
