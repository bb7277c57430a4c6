"""Start the desktop app: ``run_gui(scene)``, optionally for a timed screenshot and exit."""
from __future__ import annotations

import signal
import sys
import threading
import traceback


def run_gui(scene, screenshot=None, quit_after=None, size=(1440, 900)) -> int:
    """Open the window; with ``screenshot`` play for ``quit_after`` s, save, exit. Exit code."""
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication

    from .main_window import MainWindow

    app = QApplication.instance() or QApplication([sys.argv[0], "-name", "softbody"])
    app.setApplicationName("softbody")
    window = MainWindow(scene)
    window.resize(*size)
    window.show()
    outcome = {"code": 0}

    previous_hook = sys.excepthook

    def show_uncaught(kind, value, tb):  # anything not caught in a slot: show it, never abort
        traceback.print_exception(kind, value, tb)
        try:
            window.show_error("unexpected error", str(value) or kind.__name__)
        except Exception:  # noqa: BLE001 - the window may already be gone
            pass
        if screenshot is not None:
            outcome["code"] = 1

    sys.excepthook = show_uncaught
    previous_signals = _quit_on_signals(app, window, outcome)
    if screenshot is not None:
        def finish():
            try:
                window._readouts()  # the status bar and the plot show this very state
                window.energy_plot.refresh(window.session.history)
                window.save_window_image(screenshot)
                labels = window.status_labels
                print(f"softbody gui: saved {screenshot} at t = {window.session.time:.3f} s "
                      f"({labels['rate'].text()}, {labels['step'].text()}, {labels['fps'].text()})")
            except OSError as exc:  # e.g. a full disk: the old file, if any, is untouched
                from ..fileio import failure_message

                print(f"softbody gui: {failure_message('--screenshot', screenshot, exc)}", file=sys.stderr)
                outcome["code"] = 2
            except Exception as exc:  # noqa: BLE001
                print(f"softbody gui: --screenshot: {exc}", file=sys.stderr)
                outcome["code"] = 2
            window.close()
            app.quit()

        window.session.play()
        window._sync_play()
        # once the event loop runs: a script (or a test) knows the window is up and playing
        QTimer.singleShot(0, lambda: print(
            f"softbody gui: window open, playing; screenshot in {quit_after or 0.0:g} s",
            flush=True))
        QTimer.singleShot(int(1000 * (quit_after or 0.0)), finish)
    try:
        app.exec()
    finally:
        sys.excepthook = previous_hook
        for sig, handler in previous_signals.items():
            signal.signal(sig, handler)
    if outcome.get("signal"):
        print(f"softbody gui: closed by {signal.Signals(outcome['signal']).name}", file=sys.stderr)
    return outcome["code"]


def _quit_on_signals(app, window, outcome) -> dict:
    """Ctrl+C / SIGTERM close the window (exit 130 / 143) instead of going unheard.

    Python runs signal handlers only between bytecodes, and Qt's event loop is C++: a timer
    that calls into Python every 200 ms lets a handler run within a second.  The handler only
    schedules the close: closing from inside whatever slot it interrupted (a step, a render)
    crashed VTK's teardown now and then; from the event loop it is the user's own close.
    """
    from PySide6.QtCore import QTimer

    def close():
        window.close()
        app.quit()

    def quit_now(signum, frame):
        outcome["code"] = 128 + signum
        outcome["signal"] = signum
        QTimer.singleShot(0, close)

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, quit_now)
    wake = QTimer(app)
    wake.timeout.connect(lambda: None)
    wake.start(200)
    return previous
