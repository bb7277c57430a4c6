"""``softbody simulate``: run a scene headless, optionally save the trajectory and a JSON summary."""
from __future__ import annotations

import json
import sys
import time

import numpy as np

from ..core.errors import SceneError, SimulationDiverged
from ..fileio import atomic_path, writable_problem
from .failure import fail
from .progress import Progress, wanted
from .body_summary import body_lines, body_summaries, particle_bodies
from .scene_args import add_scene_arguments, preflight, scene_from_args, steps_note
from .stop import NoStops


def add_progress_arguments(parser) -> None:
    """--progress / --no-progress (default: a bar where stderr is a terminal)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--progress", dest="progress", action="store_true", default=None,
                       help="show the progress bar on stderr even when it is not a terminal")
    group.add_argument("--no-progress", dest="progress", action="store_false",
                       help="do not show the progress bar")


def add_parser(subparsers):
    parser = subparsers.add_parser("simulate", help="run a scene headless and save its trajectory",
                                   description="Run a scene headless and save its trajectory. "
                                               "Exit codes: 0 done, 2 bad input, 3 diverged, "
                                               "130/143 stopped by SIGINT/SIGTERM (frames so far saved).")
    add_scene_arguments(parser)
    out = parser.add_argument_group("output")
    out.add_argument("--save-every", type=int, default=None, metavar="K",
                     help="store every K-th step in --output (default: about 100 frames)")
    out.add_argument("--output", metavar="FILE.npz",
                     help="write t, x, v arrays and each particle's body index to this .npz file")
    out.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    add_progress_arguments(out)
    parser.set_defaults(run=run)
    return parser


def _fail(message: str, code: int = 2) -> int:
    return fail("simulate", message, code)


def run(args) -> int:
    stops = getattr(args, "stops", None) or NoStops()
    try:
        scene = scene_from_args(args)
    except SceneError as exc:
        return _fail(str(exc), 2)
    if args.save_every is not None and args.save_every < 1:
        return _fail(f"--save-every: must be an integer >= 1 (got {args.save_every})", 2)
    if args.output is not None:
        problem = writable_problem("--output", args.output, (".npz",))
        if problem:
            return _fail(problem, 2)
    try:
        total_steps, note = steps_note("simulate", scene.solver)
        every = args.save_every or max(1, total_steps // 100)
        frames = total_steps // every + 2 if args.output is not None else 0
        preflight("simulate", scene, frames)
    except SceneError as exc:
        return _fail(str(exc), 2)
    if note:
        print(note, file=sys.stderr)

    from ..core.simulation import Simulation

    sim = Simulation.from_scene(scene)
    frames_t, frames_x, frames_v = [sim.time], [sim.state.x.copy()], [sim.state.v.copy()]
    diverged = None
    first_step = 0.0
    progress = Progress(total_steps, "steps", enabled=wanted(args.progress))
    with stops.deferred():
        start = time.perf_counter()
        try:
            for done in range(1, total_steps + 1):
                if stops.requested:
                    break
                sim.step(1)
                if done == 1:  # compiles or loads the kernels and sets up the solver
                    first_step = time.perf_counter() - start
                if args.output is not None and (done % every == 0):
                    frames_t.append(sim.time)
                    frames_x.append(sim.state.x.copy())
                    frames_v.append(sim.state.v.copy())
                progress.update(done, sim.time)
        except SimulationDiverged as exc:
            diverged = exc
        wall = time.perf_counter() - start
        progress.end_line()

        if args.output is not None:
            if frames_t[-1] != sim.time:  # the last finite state closes the file
                frames_t.append(sim.time)
                frames_x.append(sim.state.x.copy())
                frames_v.append(sim.state.v.copy())
            try:
                with atomic_path(args.output) as temp:
                    np.savez_compressed(temp, t=np.array(frames_t), x=np.array(frames_x),
                                        v=np.array(frames_v), body=particle_bodies(sim.model))
            except OSError as exc:  # e.g. the disk filled up: the old file, if any, is untouched
                return _fail(f"--output: writing {args.output!r} failed ({exc.strerror or exc})", 1)
    interrupted = stops.requested

    energy = sim.energies()
    # "energy" keeps its four totals; per body below (a model of one body: the totals)
    per_body = energy.pop("bodies", None) or [energy]
    timed_steps = sim.steps - 1
    summary = {
        "scene": scene.title,
        "integrator": sim.integrator_name,
        "dt": sim.dt,
        "particles": sim.model.num_particles,
        "springs": sim.model.num_springs,
        "steps": sim.steps,
        "sim_seconds": sim.time,
        "wall_seconds": wall,
        "first_step_seconds": first_step,
        "realtime_factor": (sim.time / wall) if wall > 0 else None,
        # the first step pays for loading the compiled kernels and the solver's set-up
        "ms_per_step": 1e3 * (wall - first_step) / timed_steps if timed_steps > 0 else None,
        "energy": energy,
        "max_penetration": sim.max_penetration(),
        "diverged": diverged is not None,
        "interrupted": interrupted,
        "bodies": body_summaries(sim.model, per_body),
        "body": particle_bodies(sim.model).tolist(),
    }
    stats = sim.stats
    for key in ("newton_iterations", "cg_iterations", "unconverged_steps", "split_steps", "substeps",
                "coarse_level_steps", "contact_changes", "force_evaluations"):
        if key in stats:
            summary[key] = stats[key]
    if getattr(sim.integrator, "adaptive", False):
        # "steps" above counts steps of dt; the integrator's own are these
        summary.update(rtol=sim.integrator.rtol, atol=[sim.integrator.atol_x, sim.integrator.atol_v],
                       accepted_steps=stats["steps"], rejected_steps=stats["rejected_steps"],
                       located_impacts=stats["event_retries"], last_dt=stats["last_dt"],
                       stiffness_warning=stats["stiffness_warning"])
    if diverged is not None:
        summary["suggested_dt"] = diverged.suggested_dt
    if not args.json:
        print(f"{sim.integrator_name}, dt={sim.dt:g} s: {sim.steps} steps, {sim.time:.3f} s simulated "
              f"in {wall:.2f} s wall ({summary['realtime_factor'] or 0:.2f}x real time); "
              f"total energy {energy['total']:.1f} J, max penetration {summary['max_penetration']:.2e} m")
        if len(summary["bodies"]) > 1:
            for line in body_lines(summary["bodies"]):
                print(line)
        if stats.get("split_steps"):
            print(f"note: {stats['split_steps']} steps did not converge at dt={sim.dt:g} s and were taken "
                  f"as {stats['substeps']} halved substeps (each counts as one step of dt)", file=sys.stderr)
        if "accepted_steps" in summary:
            print(f"{sim.integrator_name}: rtol={summary['rtol']:g}, atol={summary['atol'][0]:g} m, "
                  f"{summary['atol'][1]:g} m/s: {summary['accepted_steps']} steps accepted, "
                  f"{summary['rejected_steps']} rejected, {stats.get('force_evaluations', 0)} force evaluations")
        if summary.get("stiffness_warning") and diverged is None:  # a divergence has its own advice
            print(f"note: {summary['stiffness_warning']}", file=sys.stderr)
        if args.output is not None:
            print(f"wrote {len(frames_t)} frames to {args.output}")
    else:
        print(json.dumps(summary))
    kept = (f"; kept {len(frames_t)} frames up to t={sim.time:.4f} s in {args.output}"
            if args.output is not None else "")
    if interrupted:
        return _fail(f"interrupted by {stops.name} at t={sim.time:.4f} s after {sim.steps} of "
                     f"{total_steps} steps{kept}", stops.exit_code)
    if diverged is not None:  # one line: the divergence, what helps, and what was kept
        return _fail(f"{diverged}{kept}", 3)
    return 0
