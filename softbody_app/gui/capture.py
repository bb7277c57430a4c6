"""Images of the window: the 3D view alone, or the whole window with the view composited in."""
from __future__ import annotations

import numpy as np
from PySide6.QtCore import QPoint, QRect
from PySide6.QtGui import QImage, QPainter


def view_pixels(plotter) -> np.ndarray:
    """The plotter's picture as rendered now: (height, width, 3) uint8."""
    return np.asarray(plotter.screenshot(return_img=True))[:, :, :3].copy()


def window_with_view(window, plotter) -> QImage:
    """``window.grab()`` with the 3D view painted over its rectangle.

    ``QWidget.grab`` cannot read the OpenGL framebuffer of the VTK widget (it comes out
    black or stale), so the view's own rendering replaces that part of the grab.
    """
    image = window.grab().toImage().convertToFormat(QImage.Format_RGB888)
    pixels = np.ascontiguousarray(view_pixels(plotter))
    height, width = pixels.shape[:2]
    view = QImage(pixels.data, width, height, 3 * width, QImage.Format_RGB888)
    widget = plotter.interactor
    corner = widget.mapTo(window, QPoint(0, 0))
    painter = QPainter(image)
    # logical coordinates: Qt scales the device-pixel picture into the widget's rectangle
    painter.drawImage(QRect(corner.x(), corner.y(), widget.width(), widget.height()), view)
    painter.end()
    return image
