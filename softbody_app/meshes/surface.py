"""Reading a closed triangle surface from a file (STL, OBJ, PLY, VTK, VTP) and checking it.

PyVista reads the formats; everything here runs once per body.  A surface that the lattice
fill cannot use (missing, unreadable, no triangles, holes, non-manifold or inconsistently
oriented edges) is a ``SceneError`` whose one-line message names the file and what is wrong.
"""
from __future__ import annotations

import contextlib
import os
import warnings
from pathlib import Path

import numpy as np

from ..core.errors import SceneError
from ..core.textfile import check_regular_file

#: a mesh file larger than this is not a body's surface (a million triangles is ~50 MB of STL)
MAX_MESH_BYTES = 512 * 2 ** 20

#: file name endings pyvista reads as surfaces, and what they are
MESH_SUFFIXES = {".stl": "STL", ".obj": "Wavefront OBJ", ".ply": "PLY", ".vtk": "legacy VTK",
                 ".vtp": "VTK PolyData"}


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """The closed surface in ``path``: vertices (V, 3) float (file units) and faces (F, 3) int64.

    Polygons are split into triangles, coincident points merged and unused points, degenerate
    and duplicate triangles dropped.  A surface that is closed and consistently oriented but
    inward-facing is flipped, so the faces returned are counter-clockwise seen from outside.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        allowed = ", ".join(s.lstrip(".") for s in MESH_SUFFIXES)
        raise SceneError(f"mesh file {path}: unsupported type {path.suffix or '(no suffix)'!r}; "
                         f"allowed: {allowed}")
    if not os.path.lexists(path):
        raise SceneError(f"mesh file {path}: no such file")
    check_regular_file(path, "mesh file", MAX_MESH_BYTES, f"a {MESH_SUFFIXES[suffix]} surface file")
    import pyvista as pv  # above the core; imported here so that a bad name fails fast

    try:
        with warnings.catch_warnings(record=True) as caught, _vtk_silenced():
            warnings.simplefilter("always")  # VTK reader failures come as warnings
            data = pv.read(str(path))
    except Exception as exc:  # pyvista/VTK raise many kinds; the user needs the file named
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SceneError(f"mesh file {path}: cannot read it as {MESH_SUFFIXES[suffix]} ({reason})") from None
    if isinstance(data, pv.MultiBlock):
        data = data.combine()
    if data is None or data.n_points == 0:
        # VTK's readers report a malformed file only as a warning, which may be switched off
        # (render.quiet): an unreadable file and an empty one both arrive here with no points
        kind = MESH_SUFFIXES[suffix]
        why = "the reader failed" if caught else "not a valid file of that type, or an empty one"
        raise SceneError(f"mesh file {path}: cannot read it as {kind}: no points found ({why})")
    try:
        surface = data.extract_surface(algorithm=None) if not isinstance(data, pv.PolyData) else data
    except TypeError:  # older pyvista: no algorithm keyword
        surface = data.extract_surface() if not isinstance(data, pv.PolyData) else data
    surface = surface.triangulate().clean()
    faces = _triangles(surface)
    if len(faces) == 0:
        raise SceneError(f"mesh file {path}: no triangles (only points or lines)")
    vertices = np.asarray(surface.points, dtype=float)
    if not np.isfinite(vertices).all():
        raise SceneError(f"mesh file {path}: a vertex coordinate is not finite")
    return close_check(vertices, faces, path)


@contextlib.contextmanager
def _vtk_silenced():
    """No VTK log or output-window text while a reader runs: a junk file makes VTK print a
    dozen lines before the one ``SceneError`` line that says what is wrong."""
    from vtkmodules.vtkCommonCore import vtkLogger, vtkObject

    cutoff = vtkLogger.GetCurrentVerbosityCutoff()
    shown = vtkObject.GetGlobalWarningDisplay()
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)
    vtkObject.GlobalWarningDisplayOff()
    try:
        yield
    finally:
        vtkLogger.SetStderrVerbosity(cutoff)
        vtkObject.SetGlobalWarningDisplay(shown)


def _triangles(surface) -> np.ndarray:
    """(F, 3) vertex ids of the triangles of a triangulated PolyData (lines, points dropped)."""
    flat = np.asarray(surface.faces, dtype=np.int64)
    if flat.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    # triangulate() leaves only triangles among the polygons: [3, a, b, c, 3, ...]
    faces = flat.reshape(-1, 4)
    if not (faces[:, 0] == 3).all():
        raise ValueError("triangulate() left a polygon that is not a triangle")
    return faces[:, 1:].copy()


def close_check(vertices, faces, name="mesh") -> tuple[np.ndarray, np.ndarray]:
    """Drop degenerate/duplicate triangles and unused vertices; raise ``SceneError`` unless the
    surface is closed (every edge in exactly two triangles) and consistently oriented (the two
    traverse it in opposite directions); flip it if it faces inward.  Returns (vertices, faces).
    """
    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    distinct = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[distinct]
    if len(faces):
        _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
        faces = faces[np.sort(first)]
    if len(faces) == 0:
        raise SceneError(f"mesh file {name}: no triangles (every triangle is degenerate)")
    used, faces = np.unique(faces, return_inverse=True)
    faces = faces.reshape(-1, 3).astype(np.int64)
    vertices = vertices[used]

    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    undirected, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    open_edges = int((counts == 1).sum())
    shared = int((counts > 2).sum())
    if open_edges or shared:
        parts = []
        if open_edges:
            parts.append(f"{open_edges} boundary edge{'s' if open_edges != 1 else ''} (holes)")
        if shared:
            parts.append(f"{shared} non-manifold edge{'s' if shared != 1 else ''} (in more than two triangles)")
        raise SceneError(f"mesh file {name}: the surface is not closed: {' and '.join(parts)}; "
                         f"a mesh body needs a closed, watertight surface")
    # closed 2-manifold: each undirected edge is in two triangles; consistent orientation means
    # they traverse it in opposite directions, so no directed edge appears twice
    _, directed_counts = np.unique(directed, axis=0, return_counts=True)
    flipped = int((directed_counts > 1).sum())
    if flipped:
        raise SceneError(f"mesh file {name}: the triangles are not consistently oriented "
                         f"({flipped} edge{'s' if flipped != 1 else ''} traversed the same way by "
                         f"both triangles); fix the face winding")
    if signed_volume(vertices, faces) < 0.0:
        faces = faces[:, ::-1].copy()
    return vertices, faces


def signed_volume(vertices, faces) -> float:
    """Volume (m^3 in file units cubed) enclosed by a closed surface; negative if it faces inward."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)
