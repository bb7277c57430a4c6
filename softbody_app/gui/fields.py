"""Number fields with a unit and a range: the building blocks of the side panels."""
from __future__ import annotations

from PySide6.QtWidgets import QDoubleSpinBox, QSpinBox


def number_field(value: float, low: float, high: float, *, unit: str = "", decimals: int = 3,
                 step: float | None = None, tip: str = "") -> QDoubleSpinBox:
    """A spin box that reports only finished edits (Enter, focus out, arrows)."""
    box = QDoubleSpinBox()
    box.setRange(low, high)
    box.setDecimals(decimals)
    box.setSingleStep(step if step is not None else 10 ** -decimals)
    box.setSuffix(f" {unit}" if unit else "")
    box.setKeyboardTracking(False)  # no rebuild per typed digit
    box.setAccelerated(True)
    box.setValue(value)
    box.setToolTip(tip + (f" ({low:g} to {high:g} {unit})".rstrip() if tip else ""))
    return box


def integer_field(value: int, low: int, high: int, *, unit: str = "", tip: str = "") -> QSpinBox:
    box = QSpinBox()
    box.setRange(low, high)
    box.setSuffix(f" {unit}" if unit else "")
    box.setKeyboardTracking(False)
    box.setValue(value)
    box.setToolTip(tip + (f" ({low} to {high})" if tip else ""))
    return box


def set_quietly(widget, value) -> None:
    """Show a value without emitting the change signal (refresh after a scene load)."""
    widget.blockSignals(True)
    try:
        if hasattr(widget, "setValue"):
            _fit_range(widget, value)
            widget.setValue(value)
        elif hasattr(widget, "setChecked"):
            widget.setChecked(bool(value))
        else:
            index = widget.findData(value)
            widget.setCurrentIndex(max(index, 0))
    finally:
        widget.blockSignals(False)


def _fit_range(box, value) -> None:
    """Widen a spin box's range (and decimals) so that it shows ``value`` as it is: a field
    must show the value the simulation runs (a scene file or ``--n 20`` may be outside the
    range the arrows offer), never a clamped one."""
    value = float(value)
    if value < box.minimum():
        box.setMinimum(value)
    if value > box.maximum():
        box.setMaximum(value)
    if hasattr(box, "decimals") and value != 0.0:
        while box.decimals() < 10 and abs(round(value, box.decimals()) - value) > 1e-9 * abs(value):
            box.setDecimals(box.decimals() + 1)
