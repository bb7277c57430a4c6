"""The smooth-case reference solution: DOP853 at rtol 1e-11, atol 1e-12, cached on disk.

The cache file is keyed by a hash of everything the solution depends on (the scene,
the duration and the solver settings) and stores those parameters next to the state,
so a stale or foreign file is never used.
"""
from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from ..core import build_model, scene_to_dict
from ..fileio import atomic_path
from .ode_system import FlatSystem

REFERENCE_METHOD = "DOP853"
REFERENCE_RTOL = 1e-11
REFERENCE_ATOL = 1e-12


def default_cache_dir() -> Path:
    return Path.home() / ".cache" / "softbody_app" / "bench"


def reference_parameters(scene, duration: float) -> dict:
    return {"scene": scene_to_dict(scene), "duration": float(duration), "method": REFERENCE_METHOD,
            "rtol": REFERENCE_RTOL, "atol": REFERENCE_ATOL, "state": "y = (x, v) flattened, m and m/s"}


def _key(params: dict) -> str:
    text = json.dumps(params, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def reference_final_state(scene, duration: float, cache_dir: Path | None = None):
    """(x, v) at ``duration`` s, each (N, 3), and a dict: cached, wall_seconds, nfev, file."""
    params = reference_parameters(scene, duration)
    params_text = json.dumps(params, sort_keys=True, default=str)
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = cache_dir / f"reference-{_key(params)}.npz"
    model = build_model(scene)
    n = model.num_particles
    if path.exists():
        try:
            data = np.load(path, allow_pickle=False)
            if str(data["parameters"]) == params_text:
                y = data["y"]
                return (y[:3 * n].reshape(n, 3), y[3 * n:].reshape(n, 3),
                        {"cached": True, "wall_seconds": float(data["wall_seconds"]),
                         "nfev": int(data["nfev"]), "file": str(path)})
        except (OSError, KeyError, ValueError):
            pass  # unreadable or foreign: recompute and overwrite
    system = FlatSystem(model)
    start = time.perf_counter()
    sol = solve_ivp(system.rhs, (0.0, duration), system.initial_y(), method=REFERENCE_METHOD,
                    rtol=REFERENCE_RTOL, atol=REFERENCE_ATOL, t_eval=[duration])
    wall = time.perf_counter() - start
    if not sol.success:
        raise RuntimeError(f"reference solution failed: {sol.message}")
    y = sol.y[:, -1]
    try:  # whole or not at all; a cache that cannot be written costs a recomputation, not the bench
        cache_dir.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as temp:  # the temporary ends in .npz: numpy adds nothing
            np.savez(temp, y=y, parameters=np.array(params_text), wall_seconds=wall, nfev=sol.nfev)
    except OSError as exc:
        print(f"softbody bench: --cache: could not save the reference to {str(path)!r} "
              f"({exc.strerror or exc}); it is computed again next time", file=sys.stderr)
    return (y[:3 * n].reshape(n, 3), y[3 * n:].reshape(n, 3),
            {"cached": False, "wall_seconds": wall, "nfev": int(sol.nfev), "file": str(path)})


def position_error(x, x_ref, edge_length: float) -> float:
    """RMS over particles of |x - x_ref|, divided by the edge length (dimensionless)."""
    return float(np.sqrt(np.mean(np.sum((x - x_ref) ** 2, axis=1))) / edge_length)
