"""The jelly cube's lattice: particle placement, spring pairs and the outer surface.

Particle (a, b, c), each index in 0..n-1 along x, y and z, has flat index
``(a * n + b) * n + c``.  Everything here runs once per model, never per step.
"""
from __future__ import annotations

import numpy as np

#: Spring type names in the order of their integer codes in ``Model.spring_type``.
SPRING_TYPES = ("structural", "shear", "bending")

#: Lattice offsets of each spring type.  Each unordered pair appears once: the
#: shear set is half of the 20 non-axis neighbours of a 3x3x3 block.
SPRING_OFFSETS = {
    "structural": ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    "shear": (
        (1, 1, 0), (1, -1, 0), (1, 0, 1), (1, 0, -1), (0, 1, 1), (0, 1, -1),
        (1, 1, 1), (1, 1, -1), (1, -1, 1), (1, -1, -1),
    ),
    "bending": ((2, 0, 0), (0, 2, 0), (0, 0, 2)),
}


def lattice_index(a, b, c, n: int):
    """Flat particle index of lattice coordinates (a, b, c)."""
    return (np.asarray(a) * n + np.asarray(b)) * n + np.asarray(c)


def rotation_matrix(axis, degrees: float) -> np.ndarray:
    """Rotation by ``degrees`` about ``axis`` (normalised here), by Rodrigues' formula."""
    axis = np.asarray(axis, dtype=float)
    norm = np.linalg.norm(axis)
    if norm == 0.0:
        raise ValueError("rotation axis must be non-zero")
    k = axis / norm
    theta = np.deg2rad(degrees)
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * cross + (1.0 - np.cos(theta)) * cross @ cross


def cube_positions(n: int, size: float, center, rotation: np.ndarray) -> np.ndarray:
    """Positions (n**3, 3) in m: centre + R((a, b, c) h - L/2) with h = L/(n-1)."""
    h = size / (n - 1)
    grid = np.stack(np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij"), axis=-1)
    local = grid.reshape(-1, 3) * h - size / 2.0
    return np.asarray(center, dtype=float) + local @ rotation.T


def spring_pairs(n: int, offsets) -> np.ndarray:
    """End indices (S, 2) of every pair (p, p + offset) that lies inside the n-cube."""
    coords = np.stack(np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij"), axis=-1)
    coords = coords.reshape(-1, 3)
    pairs = []
    for off in offsets:
        other = coords + np.asarray(off)
        inside = np.all((other >= 0) & (other < n), axis=1)
        a = coords[inside]
        b = other[inside]
        pairs.append(np.stack([lattice_index(*a.T, n), lattice_index(*b.T, n)], axis=1))
    if not pairs:
        return np.zeros((0, 2), dtype=np.int64)
    return np.concatenate(pairs).astype(np.int64)


def surface_quads(n: int) -> np.ndarray:
    """Outward-oriented quads (Q, 4) of particle indices tiling the cube's six faces."""
    quads = []
    u, w = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    u = u.ravel()
    w = w.ravel()
    # (axis, u-axis, w-axis) with u x w = +axis, so counter-clockwise order faces outward
    for axis, ua, wa in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        for side in (0, n - 1):
            corners = []
            for du, dw in ((0, 0), (1, 0), (1, 1), (0, 1)):
                abc = [None, None, None]
                abc[axis] = np.full_like(u, side)
                abc[ua] = u + du
                abc[wa] = w + dw
                corners.append(lattice_index(*abc, n))
            quad = np.stack(corners, axis=1)
            quads.append(quad if side == n - 1 else quad[:, ::-1])
    return np.concatenate(quads).astype(np.int64)
