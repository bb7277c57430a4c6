"""The banner above the 3D view: a divergence (with its one-click fix) or a caught error."""
from __future__ import annotations

from PySide6.QtCore import Signal
from PySide6.QtWidgets import QFrame, QHBoxLayout, QLabel, QPushButton

_STYLES = {
    "divergence": "QFrame#banner { background: #fdecea; border: 1px solid #c62828; border-radius: 4px; }"
                  " QLabel { color: #7f1010; }",
    "error": "QFrame#banner { background: #fff4e5; border: 1px solid #ef6c00; border-radius: 4px; }"
             " QLabel { color: #6d3a00; }",
}


class Banner(QFrame):
    use_suggested = Signal()
    use_implicit = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setObjectName("banner")
        row = QHBoxLayout(self)
        row.setContentsMargins(10, 6, 6, 6)
        self.message = QLabel("")
        self.message.setWordWrap(True)
        self.suggest = QPushButton("")
        self.suggest.clicked.connect(self.use_suggested)
        self.implicit = QPushButton("Switch to implicit Euler")
        self.implicit.clicked.connect(self.use_implicit)
        close = QPushButton("Dismiss")
        close.clicked.connect(self.hide)
        row.addWidget(self.message, 1)
        row.addWidget(self.suggest)
        row.addWidget(self.implicit)
        row.addWidget(close)
        self.kind = None
        self.hide()

    def show_divergence(self, exc, limit: float) -> None:
        """``exc`` is the core's ``SimulationDiverged``; ``limit`` the stable dt limit (s)."""
        self.kind = "divergence"
        self.setStyleSheet(_STYLES["divergence"])
        self.message.setText(
            f"<b>Simulation diverged</b> — {exc.integrator} with dt = {exc.dt * 1e3:.4g} ms at "
            f"t = {exc.time:.3f} s ({exc.reason}). Paused on the last finite state. "
            f"Stable limit for this model ≈ {limit * 1e3:.3g} ms.")
        self.suggest.setText(f"Use dt = {exc.suggested_dt * 1e3:.3g} ms and restart")
        self.suggest.show()
        self.implicit.setVisible(exc.integrator != "implicit-euler")
        self.show()

    def show_error(self, title: str, message: str) -> None:
        self.kind = "error"
        self.setStyleSheet(_STYLES["error"])
        self.message.setText(f"<b>{title}</b> — {message}")
        self.suggest.hide()
        self.implicit.hide()
        self.show()

    def clear(self) -> None:
        self.kind = None
        self.hide()
