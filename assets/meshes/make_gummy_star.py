"""Make ``gummy_star.ply``: a puffy five-pointed jelly star, the shipped closed mesh of issue 22.

Licence: ours (MIT, like the rest of softbody_app); made from nothing but the formula below.

The star is the zero level set of

    F(x, y, z) = (rho / R(theta))**2 + (z / T(rho, theta))**2 - 1,
    R(theta) = R0 (1 + a cos(5 theta)) / (1 + a),   T = T0 (1 - 0.45 (rho / R(theta))**2)

(rho, theta polar in the xy plane: five rounded arms, thick in the middle and thinner towards
the tips), contoured by marching cubes on a 56^3 grid, smoothed, decimated to about 2400
triangles and checked closed and consistently oriented (made outward).  About 1.9 m tip to
tip and 0.84 m thick at the centre: ``spacing = 0.1`` fills it with about 870 particles,
0.15 with about 270 (at ``scale = 2``, spacing 0.2 gives the same
870).  The star lies in the xy plane (face towards +z), one arm up (+y), so its arms flop
visibly when it lands flat or on a tip.

Regenerate from the repository root with ``python assets/meshes/make_gummy_star.py``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyvista as pv

R0, ARMS, A, T0 = 1.0, 5, 0.32, 0.42
OUT = Path(__file__).with_name("gummy_star.ply")


def field(points: np.ndarray) -> np.ndarray:
    x, y, z = points.T
    rho = np.hypot(x, y)
    theta = np.arctan2(y, x) - np.pi / 2          # one arm points up (+y)
    r = R0 * (1 + A * np.cos(ARMS * theta)) / (1 + A)
    s = rho / r
    thick = T0 * np.clip(1.0 - 0.45 * s ** 2, 0.2, None)
    return s ** 2 + (z / thick) ** 2 - 1.0


def make() -> pv.PolyData:
    n = 56
    grid = pv.ImageData(dimensions=(n, n, n), spacing=(2.4 / (n - 1),) * 3, origin=(-1.2, -1.2, -1.2))
    grid["F"] = field(np.asarray(grid.points))
    surface = grid.contour([0.0], scalars="F", method="marching_cubes").triangulate().clean()
    surface = surface.smooth_taubin(n_iter=30, pass_band=0.05)
    # quadric decimation keeps this surface closed here (decimate_pro tore it open)
    surface = surface.decimate(1.0 - 2400 / surface.n_cells).clean()
    return surface


if __name__ == "__main__":
    star = make()
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from softbody_app.meshes.surface import close_check   # the product's own check
    vertices, faces = close_check(np.asarray(star.points), star.faces.reshape(-1, 4)[:, 1:], OUT.name)
    out = pv.PolyData(vertices.astype(np.float32), faces=np.hstack([np.full((len(faces), 1), 3), faces]).ravel())
    out.save(OUT, binary=True)
    print(f"{OUT}: {len(vertices)} vertices, {len(faces)} triangles, "
          f"bounds {np.round(out.bounds, 3)}")
