# ---- gui section (owned by the GUI; self-contained) --------------------------------------
# GUI tests (marker ``gui``) need a display: pytest-xvfb starts Xvfb when it is installed.
# Without one they skip on a desktop, but with the environment variable CI or
# SOFTBODY_REQUIRE_GUI set (non-empty) a skip would hide a broken GUI, so the run fails
# instead (pytest exit code 4, a usage error naming the reason).
import os as _gui_os
import sys as _gui_sys

import pytest as _gui_pytest


def _gui_unavailable_reason():
    """Why GUI tests cannot run here, or None if they can."""
    if _gui_sys.platform.startswith("linux") and not (
            _gui_os.environ.get("DISPLAY") or _gui_os.environ.get("WAYLAND_DISPLAY")):
        return "no display: install Xvfb (pytest-xvfb starts it; see README.md, Development)"
    try:
        import PySide6  # noqa: F401
        import pytestqt  # noqa: F401
    except ImportError as exc:
        return f"GUI dependency missing: {exc.name}"
    return None


def _gui_require_display(config, items):
    """Skip the GUI tests without a display, or fail the run if CI requires them."""
    gui_items = [item for item in items if item.get_closest_marker("gui")]
    if not gui_items:
        return
    reason = _gui_unavailable_reason()
    if reason is None:
        return
    required_by = [name for name in ("CI", "SOFTBODY_REQUIRE_GUI") if _gui_os.environ.get(name)]
    if required_by:
        raise _gui_pytest.UsageError(
            f"{required_by[0]} is set and {len(gui_items)} GUI tests would skip ({reason}); "
            "install Xvfb and the xcb libraries listed in README.md (Development)")
    for item in gui_items:
        item.add_marker(_gui_pytest.mark.skip(reason=reason))


# pytest takes hooks from conftest only under their pytest_ names: another section that
# needs this hook too must call _gui_require_display(config, items) from its own one
def pytest_collection_modifyitems(config, items):
    _gui_require_display(config, items)
# ---- end of gui section --------------------------------------------------------------------


# ---- render section ------------------------------------------------------------------------
import pytest as _render_pytest


@_render_pytest.fixture
def close_plotters():
    """Close every pyvista plotter after the test, even when it fails, so no X connection
    outlives the test's Xvfb (the render test modules use it for every test)."""
    yield
    import pyvista

    pyvista.close_all()
