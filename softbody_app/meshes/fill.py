"""Lattice points inside a closed triangle surface: ray parity along z, exact at edges and vertices.

For every lattice column (x_i, y_j) a ray runs along +z; a lattice point is inside when the
ray from it crosses the surface an odd number of times.  Which triangles a column crosses is
decided in the xy projection with edge functions and a fixed tie rule: a column exactly on a
projected edge or vertex is treated as if moved by an infinitesimal (1, delta) in xy (the
rasteriser's top-left rule, a symbolic perturbation).  Each edge function is computed from its
two end vertices in a fixed order, so the two triangles of a shared edge see the same number
with opposite signs: a column through an edge is counted by exactly one of them (or by both or
neither where the edge is a silhouette), never by a rounding accident, and parity stays right.
Vectorized with numpy over (triangle, column) candidates; runs once per body.
"""
from __future__ import annotations

import numpy as np

from ..core.errors import SceneError

#: lattice boxes above this many points (the dense inside/outside grid) are refused
MAX_GRID_POINTS = 30_000_000
#: (triangle, column) candidate pairs handled at once, to bound temporary memory
CHUNK = 2_000_000


def lattice_box(vertices, spacing) -> tuple[np.ndarray, np.ndarray]:
    """(origin (3,), counts (3,) int): a lattice of ``spacing`` (m, scalar or (3,)) over the
    surface's bounding box, centred in it so that a symmetric shape gets a symmetric fill."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    h = np.broadcast_to(np.asarray(spacing, dtype=float), (3,))
    steps = np.floor((hi - lo) / h + 1e-9).astype(np.int64)
    origin = lo + 0.5 * ((hi - lo) - steps * h)
    return origin, steps + 1


def fill_lattice(vertices, faces, spacing, name: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Lattice points strictly inside the closed surface (``vertices`` (V, 3) m, outward or
    inward ``faces`` (F, 3)).

    Returns ``lattice`` (M, 3) int64 coordinates, the smallest of each axis 0, and ``origin``
    (3,) m: lattice point c sits at ``origin + c * spacing``.  Points exactly on the surface
    may fall either way.  ``name`` (the file) is used in error messages.
    """
    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    h = np.broadcast_to(np.asarray(spacing, dtype=float), (3,)).copy()
    with np.errstate(over="ignore"):
        extent = vertices.max(axis=0) - vertices.min(axis=0)
    if not (np.isfinite(h).all() and (h > 0).all()):
        raise SceneError(f"mesh file {name}: spacing must be a length > 0 m (got {spacing!r})")
    with np.errstate(over="ignore"):  # a huge extent over h: count in float before int64 wraps
        total = float(np.prod(np.floor(extent / h + 1e-9) + 1.0))
    if not total <= MAX_GRID_POINTS:
        counts = np.floor(extent / h + 1e-9) + 1.0
        raise SceneError(f"mesh file {name}: spacing {_fmt(h)} m makes a {counts[0]:.3g}x{counts[1]:.3g}x"
                         f"{counts[2]:.3g} lattice box, over {MAX_GRID_POINTS:.0e} points; "
                         f"use a larger spacing")
    origin, counts = lattice_box(vertices, h)
    inside = inside_grid(vertices, faces, origin, h, counts)
    lattice = np.argwhere(inside).astype(np.int64)
    if len(lattice) == 0:
        across = float(extent.min())
        raise SceneError(f"mesh file {name}: no lattice point inside at spacing {_fmt(h)} m; the mesh "
                         f"is {across:.3g} m across at its thinnest; use spacing < {across / 2:.3g} m")
    low = lattice.min(axis=0)
    return lattice - low, origin + low * h


def _fmt(h):
    return f"{h[0]:g}" if (h == h[0]).all() else "(" + ", ".join(f"{v:g}" for v in h) + ")"


def inside_grid(vertices, faces, origin, spacing, counts) -> np.ndarray:
    """(nx, ny, nz) bool: lattice point (i, j, k) at origin + (i, j, k) * spacing is inside."""
    nx, ny, nz = (int(c) for c in counts)
    ox, oy, oz = origin
    hx, hy, hz = spacing
    tri = vertices[faces]                               # (F, 3 corners, 3)
    # each triangle's columns: the lattice x, y inside its projected bounding box
    i0 = np.clip(np.ceil((tri[:, :, 0].min(axis=1) - ox) / hx), 0, nx).astype(np.int64)
    i1 = np.clip(np.floor((tri[:, :, 0].max(axis=1) - ox) / hx), -1, nx - 1).astype(np.int64)
    j0 = np.clip(np.ceil((tri[:, :, 1].min(axis=1) - oy) / hy), 0, ny).astype(np.int64)
    j1 = np.clip(np.floor((tri[:, :, 1].max(axis=1) - oy) / hy), -1, ny - 1).astype(np.int64)
    wi = np.maximum(i1 - i0 + 1, 0)
    wj = np.maximum(j1 - j0 + 1, 0)
    per = wi * wj
    # the crossings of each column, as a count of how many lie above each lattice k
    above = np.zeros((nx * ny, nz + 1), dtype=np.int32)
    bounds = np.concatenate([[0], np.cumsum(per)])
    start = 0
    while start < len(faces):
        # a chunk of whole triangles whose candidates fit in CHUNK (at least one triangle)
        stop = int(np.searchsorted(bounds, bounds[start] + CHUNK, side="right")) - 1
        stop = min(max(stop, start + 1), len(faces))
        _crossings(vertices, faces[start:stop], i0[start:stop], j0[start:stop], wi[start:stop],
                   per[start:stop], origin, spacing, ny, nz, above)
        start = stop
    # above[c, t] counts crossings with t lattice points below them; point k has
    # sum_{t > k} of them above it
    count = np.cumsum(above[:, ::-1], axis=1)[:, ::-1]
    odd = (count[:, 1:] & 1).astype(bool)
    return odd.reshape(nx, ny, nz)


def _edge(a, b, px, py):
    """Edge function (b - a) x (p - a) in xy, for arrays of points; exact sign symmetry comes
    from the caller always passing the edge's ends in the same (vertex id) order."""
    return (b[:, 0] - a[:, 0]) * (py - a[:, 1]) - (b[:, 1] - a[:, 1]) * (px - a[:, 0])


def _crossings(vertices, faces, i0, j0, wi, per, origin, spacing, ny, nz, above):
    total = int(per.sum())
    if total == 0:
        return
    tri_of = np.repeat(np.arange(len(faces)), per)
    local = np.arange(total) - np.repeat(np.cumsum(per) - per, per)
    ci = i0[tri_of] + local % wi[tri_of]
    cj = j0[tri_of] + local // wi[tri_of]
    px = origin[0] + ci * spacing[0]
    py = origin[1] + cj * spacing[1]
    f = faces[tri_of]
    v = [vertices[f[:, k]] for k in range(3)]
    # orientation of the projected triangle; degenerate (edge-on) ones are never crossed by a
    # perturbed ray
    area = (v[1][:, 0] - v[0][:, 0]) * (v[2][:, 1] - v[0][:, 1]) - (v[1][:, 1] - v[0][:, 1]) * (v[2][:, 0] - v[0][:, 0])
    ccw = np.where(area > 0, 1.0, np.where(area < 0, -1.0, 0.0))
    hit = ccw != 0
    weights = []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        ida, idb = f[:, a], f[:, b]
        swap = ida > idb
        lo = np.where(swap[:, None], v[b], v[a])
        hi = np.where(swap[:, None], v[a], v[b])
        e = _edge(lo, hi, px, py) * np.where(swap, -1.0, 1.0)   # edge a -> b, exact antisymmetry
        # the projected triangle, made counter-clockwise, has its inside on the left of each
        # edge; on the edge (e == 0) the perturbed column is inside when (1, delta) points left
        dx = (v[b][:, 0] - v[a][:, 0]) * ccw
        dy = (v[b][:, 1] - v[a][:, 1]) * ccw
        e = e * ccw
        hit &= (e > 0) | ((e == 0) & ((dy < 0) | ((dy == 0) & (dx > 0))))
        weights.append(e)
    if not hit.any():
        return
    # barycentric weight of each corner = edge function of the opposite edge / twice the area
    w_total = weights[0] + weights[1] + weights[2]
    sel = np.nonzero(hit)[0]
    w0, w1, w2 = (weights[k][sel] for k in (1, 2, 0))  # opposite edges of corners 0, 1, 2
    z = (w0 * v[0][sel, 2] + w1 * v[1][sel, 2] + w2 * v[2][sel, 2]) / w_total[sel]
    # lattice points below the crossing: k with origin_z + k h_z < z
    t = np.clip(np.ceil((z - origin[2]) / spacing[2]), 0, nz).astype(np.int64)
    column = ci[sel] * ny + cj[sel]
    np.add.at(above, (column, t), 1)
