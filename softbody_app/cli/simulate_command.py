"""``softbody simulate``: run a scene headless, optionally save the trajectory and a JSON summary."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ..core.errors import SceneError, SimulationDiverged
from .failure import fail
from .scene_args import add_scene_arguments, scene_from_args


def add_parser(subparsers):
    parser = subparsers.add_parser("simulate", help="run a scene headless and save its trajectory",
                                   description="Run a scene headless and save its trajectory.")
    add_scene_arguments(parser)
    out = parser.add_argument_group("output")
    out.add_argument("--save-every", type=int, default=None, metavar="K",
                     help="store every K-th step in --output (default: about 100 frames)")
    out.add_argument("--output", metavar="FILE.npz", help="write t, x, v arrays to this .npz file")
    out.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    parser.set_defaults(run=run)
    return parser


def _fail(message: str, code: int = 2) -> int:
    return fail("simulate", message, code)


def run(args) -> int:
    from ..core.simulation import Simulation

    try:
        scene = scene_from_args(args)
    except SceneError as exc:
        return _fail(str(exc), 2)
    if args.save_every is not None and args.save_every < 1:
        return _fail(f"--save-every: must be an integer >= 1 (got {args.save_every})", 2)
    if args.output:
        out = Path(args.output)
        if out.suffix != ".npz":
            return _fail(f"--output: must be a path ending in .npz (got {args.output!r})", 2)
        if not out.parent.exists() or (out.exists() and out.is_dir()):
            return _fail(f"--output: directory {str(out.parent)!r} does not exist", 2)

    sim = Simulation.from_scene(scene)
    total_steps = int(round(scene.solver.duration / scene.solver.dt))
    every = args.save_every or max(1, total_steps // 100)
    frames_t, frames_x, frames_v = [sim.time], [sim.state.x.copy()], [sim.state.v.copy()]
    diverged = None
    start = time.perf_counter()
    try:
        for state in sim.steps_in_chunks(total_steps, every):
            if args.output:
                frames_t.append(state.t)
                frames_x.append(state.x.copy())
                frames_v.append(state.v.copy())
    except SimulationDiverged as exc:
        diverged = exc
    wall = time.perf_counter() - start

    if args.output:
        if frames_t[-1] != sim.time:  # the last finite state closes the file
            frames_t.append(sim.time)
            frames_x.append(sim.state.x.copy())
            frames_v.append(sim.state.v.copy())
        np.savez_compressed(args.output, t=np.array(frames_t), x=np.array(frames_x), v=np.array(frames_v))

    energy = sim.energies()
    summary = {
        "scene": scene.title,
        "integrator": sim.integrator_name,
        "dt": sim.dt,
        "particles": sim.model.num_particles,
        "springs": sim.model.num_springs,
        "steps": sim.steps,
        "sim_seconds": sim.time,
        "wall_seconds": wall,
        "realtime_factor": (sim.time / wall) if wall > 0 else None,
        "ms_per_step": 1e3 * wall / sim.steps if sim.steps else None,
        "energy": energy,
        "max_penetration": sim.max_penetration(),
        "diverged": diverged is not None,
    }
    stats = sim.stats
    for key in ("newton_iterations", "cg_iterations", "unconverged_steps", "split_steps", "substeps",
                "coarse_level_steps", "contact_changes", "force_evaluations"):
        if key in stats:
            summary[key] = stats[key]
    if diverged is not None:
        summary["suggested_dt"] = diverged.suggested_dt
    if not args.json:
        print(f"{sim.integrator_name}, dt={sim.dt:g} s: {sim.steps} steps, {sim.time:.3f} s simulated "
              f"in {wall:.2f} s wall ({summary['realtime_factor'] or 0:.2f}x real time); "
              f"total energy {energy['total']:.1f} J, max penetration {summary['max_penetration']:.2e} m")
        if stats.get("split_steps"):
            print(f"note: {stats['split_steps']} steps did not converge at dt={sim.dt:g} s and were taken "
                  f"as {stats['substeps']} halved substeps (each counts as one step of dt)", file=sys.stderr)
        if args.output:
            print(f"wrote {len(frames_t)} frames to {args.output}")
    else:
        print(json.dumps(summary))
    if diverged is not None:
        return _fail(str(diverged), 3)
    return 0
