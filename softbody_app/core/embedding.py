"""A drawn surface carried by a body's lattice: trilinear embedding of its vertices (numpy only).

Each surface vertex is tied to one lattice cell, the cube of 8 lattice points c + {0, 1}^3,
and drawn at ``sum_k weights[:, k] * x[cells[:, k]]``.  The weights are the trilinear ones of
the vertex's position in that cell, so the rest vertex is reproduced exactly and any affine
motion of the lattice (a rigid motion, a uniform stretch) moves the vertex exactly with it.

Which cell: the cell containing the vertex if all 8 of its corners are particles; else the
nearest such complete cell (the weights are then extrapolated: some lie outside [0, 1], they
still sum to 1 and still reproduce the vertex and affine motions); else, when the body has no
complete cell at all, the nearest particle with weight 1 (the vertex then sits on it).

Contract with ``build_model``: ``embed(vertices_local, lattice, spacing=1, origin=0)`` takes
the vertices in the body frame in which lattice point c sits at ``origin + c * spacing``
(before the body's rotation and placement; ``build_model`` passes them in lattice units,
``(v - offset) / spacing``, with the defaults), and returns LOCAL particle ids (rows of
``lattice``); the caller adds the body's start offset to get global ids.
"""
from __future__ import annotations

import numpy as np

#: corner offsets of a cell, in the order of the columns of ``cells`` and ``weights``
CORNERS = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], dtype=np.int64)
#: vertices (outside every complete cell) compared with all cells at once, to bound memory
_CHUNK = 4_000_000


def embed(vertices_local, lattice, spacing=1.0, origin=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Trilinear embedding of ``vertices_local`` (V, 3) m in the lattice ``lattice`` (M, 3) int
    of ``spacing`` (m, scalar or (3,)) whose point c sits at ``origin + c * spacing``.

    Returns ``cells`` (V, 8) int64 local particle ids (rows of ``lattice``) and ``weights``
    (V, 8) float, each row summing to 1, the columns in the corner order ``CORNERS``.
    """
    vertices = np.asarray(vertices_local, dtype=float).reshape(-1, 3)
    lattice = np.asarray(lattice, dtype=np.int64).reshape(-1, 3)
    h = np.broadcast_to(np.asarray(spacing, dtype=float), (3,))
    if len(lattice) == 0:
        raise ValueError("embed: the lattice has no points")
    u = (vertices - np.asarray(origin, dtype=float)) / h        # vertex in lattice units
    low = lattice.min(axis=0)
    dims = lattice.max(axis=0) - low + 1
    ids = np.full(tuple(dims), -1, dtype=np.int64)              # dense lookup: coords -> id
    ids[tuple((lattice - low).T)] = np.arange(len(lattice))

    # complete cells: base corners b (relative to low) whose 8 corners all exist
    present = ids >= 0
    inner = present[:-1, :-1, :-1].copy() if (dims > 1).all() else np.zeros((0, 0, 0), bool)
    if inner.size:
        for a, b, c in CORNERS[1:]:
            inner &= present[a:dims[0] - 1 + a, b:dims[1] - 1 + b, c:dims[2] - 1 + c]
    complete = np.argwhere(inner)                                # (C, 3) base corners
    if len(complete) == 0:
        return _nearest_particle(u, lattice)

    base = np.floor(u).astype(np.int64) - low                    # the containing cell
    in_box = np.all((base >= 0) & (base < dims - 1), axis=1)
    ok = np.zeros(len(u), dtype=bool)
    ok[in_box] = inner[tuple(base[in_box].T)]
    missing = np.nonzero(~ok)[0]
    if len(missing):
        base[missing] = _nearest_cells(u[missing] - low, inner, complete)

    t = u - (base + low)                                          # position in the cell
    corner = base[:, None, :] + CORNERS[None, :, :]               # (V, 8, 3)
    cells = ids[corner[..., 0], corner[..., 1], corner[..., 2]]
    wx = np.where(CORNERS[None, :, 0] == 1, t[:, None, 0], 1.0 - t[:, None, 0])
    wy = np.where(CORNERS[None, :, 1] == 1, t[:, None, 1], 1.0 - t[:, None, 1])
    wz = np.where(CORNERS[None, :, 2] == 1, t[:, None, 2], 1.0 - t[:, None, 2])
    return cells, wx * wy * wz


def _nearest_cells(u, inner, complete) -> np.ndarray:
    """Base corner (P, 3) of the complete cell nearest each point (P, 3), in lattice units:
    the smallest distance from the point to the cell's cube, ties to the nearest centre.

    Searched in a growing block of cells around the point's own cell: a cell found at box
    distance d <= R - 1 inside the block of radius R is nearer than any cell outside it
    (those are at least R - 1 away), so only points with no such cell look further, and the
    few left after the largest block are compared with every complete cell.
    """
    out = np.empty((len(u), 3), dtype=np.int64)
    pending = np.arange(len(u))
    shape = np.array(inner.shape)
    for radius in (2, 4, 8):
        if not len(pending):
            return out
        r = np.arange(-radius, radius + 1)
        offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
        rows = max(1, _CHUNK // len(offsets))
        still = []
        for start in range(0, len(pending), rows):
            idx = pending[start:start + rows]
            p = u[idx]
            cand = np.floor(p).astype(np.int64)[:, None, :] + offsets[None, :, :]   # (P, K, 3)
            inside = np.all((cand >= 0) & (cand < shape), axis=2)
            ok = np.zeros(inside.shape, dtype=bool)
            ok[inside] = inner[tuple(cand[inside].T)]
            best, key = _closest(p, cand, ok)
            found = key < (radius - 1.0) ** 2 * 1e3 + 1e-9
            out[idx[found]] = best[found]
            still.append(idx[~found])
        pending = np.concatenate(still) if still else pending[:0]
    rows = max(1, _CHUNK // max(len(complete), 1))
    for start in range(0, len(pending), rows):
        idx = pending[start:start + rows]
        cand = np.broadcast_to(complete[None], (len(idx),) + complete.shape)
        best, _ = _closest(u[idx], cand, np.ones(cand.shape[:2], dtype=bool))
        out[idx] = best
    return out


def _closest(p, cand, ok):
    """Per point (P, 3), the candidate cell base (P, K, 3) with ``ok`` nearest by (box distance,
    centre distance), and its key 1e3 * box^2 + centre^2 (inf where no candidate is ok)."""
    lo = cand.astype(float)
    gap = np.maximum(np.maximum(lo - p[:, None, :], p[:, None, :] - (lo + 1.0)), 0.0)
    box = np.einsum("pcd,pcd->pc", gap, gap)
    mid = p[:, None, :] - (lo + 0.5)
    # lexicographic (box distance, centre distance): the centre term stays below 1e3 for
    # every candidate that can win (within a few cells)
    key = np.where(ok, box * 1e3 + np.einsum("pcd,pcd->pc", mid, mid), np.inf)
    pick = np.argmin(key, axis=1)
    rows = np.arange(len(p))
    return cand[rows, pick], key[rows, pick]


def _nearest_particle(u, lattice):
    """No complete cell: each vertex on its nearest particle (weight 1 on column 0)."""
    cells = np.empty((len(u), 8), dtype=np.int64)
    rows = max(1, _CHUNK // len(lattice))
    for start in range(0, len(u), rows):
        d = u[start:start + rows, None, :] - lattice[None, :, :]
        cells[start:start + rows] = np.argmin(np.einsum("pcd,pcd->pc", d, d), axis=1)[:, None]
    weights = np.zeros((len(u), 8))
    weights[:, 0] = 1.0
    return cells, weights


def embedded_points(x, cells, weights) -> np.ndarray:
    """Drawn vertices (V, 3): ``sum_k weights[:, k] * x[cells[:, k]]`` for positions x (N, 3)."""
    return np.einsum("vk,vkd->vd", weights, np.asarray(x)[cells])


def icosphere(radius: float, subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward triangle sphere of ``radius`` m centred at 0 (vertices (V, 3), faces
    (F, 3)), for drawing sphere bodies: 20 * 4**subdivisions triangles, vertices on the sphere."""
    t = (1.0 + 5.0 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], np.int64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(int(subdivisions)):
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        mid = v[unique[:, 0]] + v[unique[:, 1]]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = inverse.reshape(3, -1).T + len(v)        # midpoints of edges 01, 12, 20 of each face
        v = np.concatenate([v, mid])
        f = np.concatenate([np.stack([f[:, 0], m[:, 0], m[:, 2]], 1), np.stack([f[:, 1], m[:, 1], m[:, 0]], 1),
                            np.stack([f[:, 2], m[:, 2], m[:, 1]], 1), m])
    return v * float(radius), f
