"""``softbody bench --only sweep``: a 36-point sweep on every core against the same points one after another.

The points are 2 s runs of explicit Euler on the default cube (plane preset, n = 10, dt = 1 ms)
over a 6 x 6 grid of K and D where every run is stable, so every point costs the same.  One
after another: ``sweep.point.run_point`` on each point in this process, warm (its kernels
loaded first).  On every core: ``run_sweep`` with the processes executor, timed from the call
to its return, so the workers' start-up, their warm-up and the output files are inside it.
The issue's target is a ratio of at most 0.6 on this 2-core machine.
"""
from __future__ import annotations

import os
import resource
import tempfile
import time

from ..core import load_preset
from ..sweep.columns import RECORD_COLUMNS, TIMING_COLUMNS
from ..sweep.executors import default_workers
from ..sweep.grid import build_points, parse_vary
from ..sweep.point import run_point, warm_up
from ..sweep.runner import Sweep, run_sweep
from .machine import load_average

VARY = ("spring-k=1500:4000:6", "damper-k=30:80:6")
TARGET_RATIO = 0.6


def _unpin() -> None:
    """Undo the other sections' pinning to one core: this one measures using them all."""
    try:
        os.sched_setaffinity(0, range(os.cpu_count() or 1))
    except (AttributeError, OSError):
        pass


def run_sweep_bench(quick: bool = False, workers: int | None = None, n: int = 10,
                    duration: float | None = None) -> dict:
    duration = duration if duration is not None else (0.5 if quick else 2.0)
    scene = load_preset("plane").with_values({
        "body.n": n, "solver.integrator": "explicit-euler", "solver.dt": 0.001,
        "solver.duration": duration})
    parameters = [parse_vary(v) for v in VARY]
    points = build_points(scene, parameters)
    _unpin()
    workers = workers or default_workers()
    load_before = load_average()
    warm_up("explicit-euler")
    start, cpu = time.perf_counter(), time.process_time()
    serial = [run_point((p.index, p.scene)) for p in points]
    serial_seconds = time.perf_counter() - start
    serial_cpu = time.process_time() - cpu
    with tempfile.TemporaryDirectory(prefix="softbody-sweep-bench-") as folder:
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        start, cpu = time.perf_counter(), time.process_time()
        result = run_sweep(Sweep(scene, parameters, "softbody bench --only sweep"), folder,
                           executor="processes", workers=workers)
        parallel_seconds = time.perf_counter() - start
        # the workers are reaped when the sweep ends, so their CPU time is in RUSAGE_CHILDREN
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        parallel_cpu = (time.process_time() - cpu + after.ru_utime - children.ru_utime
                        + after.ru_stime - children.ru_stime)
    keep = [c for c in RECORD_COLUMNS if c not in TIMING_COLUMNS]
    same = [{c: r[c] for c in keep} for r in serial] == [{c: r[c] for c in keep} for r in result["rows"]]
    return {
        "points": len(points), "n": n, "duration": duration, "workers": workers,
        "cores": os.cpu_count(), "serial_seconds": serial_seconds, "parallel_seconds": parallel_seconds,
        "ratio": parallel_seconds / serial_seconds,
        "serial_point_seconds": sum(r["wall_seconds"] for r in serial) / len(serial),
        "worker_point_seconds": sum(r["wall_seconds"] for r in result["rows"]) / len(serial),
        "stable_points": sum(r["status"] == "ok" for r in serial), "same_table": same,
        # CPU seconds per wall second: how many cores each run really got on a shared host
        "serial_cores": serial_cpu / serial_seconds, "parallel_cores": parallel_cpu / parallel_seconds,
        "serial_cpu": serial_cpu, "parallel_cpu": parallel_cpu,
        # an estimate, not a measurement: the sweep's CPU time spread over its workers against
        # the serial run's CPU time, as if each run had had its cores to itself
        "cpu_ratio": parallel_cpu / workers / serial_cpu,
        "load_before": load_before, "load_after": load_average(),
    }


def format_sweep_bench(r: dict) -> str:
    verdict = "ok" if r["ratio"] <= TARGET_RATIO else "missed"
    return "\n".join([
        "## Sweep on every core",
        "",
        f"{r['points']} points (K x D, {' and '.join(VARY)}), each {r['duration']:g} s of explicit Euler at "
        f"dt = 1 ms on the plane preset, n = {r['n']} ({r['stable_points']} of {r['points']} stable):",
        "",
        "| run | wall s | mean s per point (inside the run) |",
        "|---|---|---|",
        f"| one after another, this process (warm) | {r['serial_seconds']:.2f} | {r['serial_point_seconds']:.3f} |",
        f"| softbody sweep, {r['workers']} worker processes | {r['parallel_seconds']:.2f} | "
        f"{r['worker_point_seconds']:.3f} |",
        "",
        f"Ratio {r['ratio']:.2f} (target <= {TARGET_RATIO}: {verdict}) on {r['cores']} cores; the sweep's time "
        f"includes starting and warming its workers and writing its outputs. Same table bit for bit "
        f"(all but wall_seconds): {'yes' if r['same_table'] else 'NO'}. Load average before "
        f"{r['load_before']}, after {r['load_after']}. Cores obtained (CPU seconds per wall second, "
        f"workers included): one after another {r['serial_cores']:.2f}, the sweep {r['parallel_cores']:.2f} "
        f"of {r['cores']}. On a shared host the scheduler's autogroups give this session about its fair "
        f"share of the machine however many processes it runs, so with busy neighbours the sweep gets "
        f"less than its {r['workers']} cores and the ratio is pessimistic. CPU time: the sweep "
        f"{r['parallel_cpu']:.1f} s (its workers, their start-up and the outputs included), one after "
        f"another {r['serial_cpu']:.1f} s; spread over {r['workers']} workers that is "
        f"{r['cpu_ratio']:.2f} of the serial run (an estimate of the ratio on an otherwise idle "
        f"machine, not a measurement).",
        "",
    ])
