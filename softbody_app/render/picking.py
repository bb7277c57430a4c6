"""Screen to world for the user's hand: which particle is under the cursor, and where the
cursor is on the plane through a point facing the camera (pyvista/VTK, no Qt).

Display coordinates are VTK's: pixels from the render window's lower-left corner.
"""
from __future__ import annotations

import numpy as np
import vtk


def pick_particle(plotter, view, display_x: float, display_y: float, positions) -> int | None:
    """The particle nearest the body's point under (display_x, display_y), or None if the
    cursor is not on the body.  VTK's cell picker finds the point on whatever draws the body
    (surface, particles, springs: ``SceneView.body_actors``; the colliders are not
    pickable here); the particle is the nearest of ``positions`` (N, 3) m."""
    picker = vtk.vtkCellPicker()
    picker.SetTolerance(0.002)
    picker.PickFromListOn()
    for actor in view.body_actors():
        picker.AddPickList(actor)
    if not picker.Pick(float(display_x), float(display_y), 0.0, plotter.renderer):
        return None
    point = np.array(picker.GetPickPosition())
    x = np.asarray(positions)
    return int(np.argmin(np.einsum("ij,ij->i", x - point, x - point)))


def display_ray(plotter, display_x: float, display_y: float):
    """The world points (2, 3) m on the near and far clipping planes under a display point."""
    renderer = plotter.renderer
    ends = []
    for depth in (0.0, 1.0):
        renderer.SetDisplayPoint(float(display_x), float(display_y), depth)
        renderer.DisplayToWorld()
        w = np.array(renderer.GetWorldPoint())
        ends.append(w[:3] / w[3])
    return np.array(ends)


def view_direction(plotter) -> np.ndarray:
    """Unit vector from the camera into the scene."""
    camera = plotter.renderer.GetActiveCamera()
    d = np.asarray(camera.GetFocalPoint()) - np.asarray(camera.GetPosition())
    return d / np.linalg.norm(d)


def drag_point(plotter, display_x: float, display_y: float, anchor) -> np.ndarray:
    """Where the cursor's ray meets the plane through ``anchor`` (m) facing the camera."""
    near, far = display_ray(plotter, display_x, display_y)
    normal = view_direction(plotter)
    ray = far - near
    along = float(ray @ normal)
    if abs(along) < 1e-12:
        return np.asarray(anchor, dtype=float).copy()
    s = float((np.asarray(anchor) - near) @ normal) / along
    return near + s * ray


def world_to_display(plotter, point) -> np.ndarray:
    """Display coordinates (x, y) of a world point (for tests and overlays)."""
    renderer = plotter.renderer
    renderer.SetWorldPoint(*np.asarray(point, dtype=float), 1.0)
    renderer.WorldToDisplay()
    return np.array(renderer.GetDisplayPoint()[:2])
