"""Geometry for the body-contact tests, independent of the contact code (plain functions).

``winding_numbers`` (inside or outside a closed triangle surface) and ``distance_to_triangles``
(exact point-triangle distances), both in numpy.
"""
from __future__ import annotations

import numpy as np


def winding_numbers(points, vertices, triangles):
    """Generalised winding number (1 inside, 0 outside) of each point about a closed surface.

    The sum of the triangles' signed solid angles over 4 pi (Van Oosterom and Strackee 1983);
    independent of the contact code, for the tests' inside-ness checks.
    """
    a = vertices[triangles[:, 0]][None] - points[:, None]
    b = vertices[triangles[:, 1]][None] - points[:, None]
    c = vertices[triangles[:, 2]][None] - points[:, None]
    la, lb, lc = (np.linalg.norm(u, axis=2) for u in (a, b, c))
    numerator = np.einsum("pti,pti->pt", a, np.cross(b, c))
    denominator = (la * lb * lc + np.einsum("pti,pti->pt", a, b) * lc
                   + np.einsum("pti,pti->pt", b, c) * la + np.einsum("pti,pti->pt", c, a) * lb)
    return 2.0 * np.arctan2(numerator, denominator).sum(axis=1) / (4.0 * np.pi)


def distance_to_triangles(points, vertices, triangles):
    """Distance (m) of each point to the nearest of the triangles (closest points, exact)."""
    p = points[:, None]
    a = vertices[triangles[:, 0]][None]
    b = vertices[triangles[:, 1]][None]
    c = vertices[triangles[:, 2]][None]
    # minimise |a + s (b - a) + t (c - a) - p| over the triangle: the interior stationary
    # point if it lies inside, else the best of the three edges
    e0, e1, g = b - a, c - a, p - a
    d00 = (e0 * e0).sum(-1)
    d01 = (e0 * e1).sum(-1)
    d11 = (e1 * e1).sum(-1)
    d20 = (g * e0).sum(-1)
    d21 = (g * e1).sum(-1)
    den = d00 * d11 - d01 * d01
    s = (d11 * d20 - d01 * d21) / den
    t = (d00 * d21 - d01 * d20) / den
    inside = (s >= 0) & (t >= 0) & (s + t <= 1)
    best = np.where(inside, np.linalg.norm(g - s[..., None] * e0 - t[..., None] * e1, axis=-1),
                    np.inf)
    for u, w in ((a, b), (b, c), (c, a)):
        edge = w - u
        h = np.clip(((p - u) * edge).sum(-1) / (edge * edge).sum(-1), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - u - h[..., None] * edge, axis=-1))
    return best.min(axis=1)
