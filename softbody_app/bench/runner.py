"""Run the bench sections of a ``BenchConfig`` and write report.md, CSVs and PNGs to a folder."""
from __future__ import annotations

import time
from pathlib import Path

from ..core import Simulation, build_model, load_preset
from ..core.simulation import implicit_options
from . import contact_precision, plots, report, scaling, stability, work_precision
from .machine import load_average, machine_info, pin_to_one_core
from .progress import Progress
from .timing import available_adaptive, available_integrators

#: a 1-min load average above this during the run means other work shared the machine
#: (the bench itself, pinned to one core, accounts for about 1)
SHARED_LOAD = 1.5


def warm_up(integrators, adaptive=()):
    """Load numba's compiled kernels and first-call caches before anything is timed."""
    scene = load_preset("plane").with_values({"body.n": 3})
    model = build_model(scene)
    for name in integrators:
        Simulation(model, name, 0.001, **implicit_options(scene.solver)).step(2)
    for name in adaptive:
        Simulation(model, name, 0.001, rtol=1e-6, atol=1e-6).advance(0.002)


def run_bench(config, out_dir, cache_dir=None, progress_stream=None, show_progress=True,
              pin=True, command="softbody bench") -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    machine = machine_info()
    pinning = pin_to_one_core() if pin else "not pinned (pin=False)"
    start = time.perf_counter()
    integrators = available_integrators(config.integrators)
    adaptive = available_adaptive(config.adaptive_integrators)
    skipped = [f"{name}: not available in softbody_app.core yet"
               for name in config.integrators + config.adaptive_integrators
               if name not in integrators + adaptive]
    total = 0
    if "work-precision" in config.sections:
        total += work_precision.smooth_task_count(config, integrators, adaptive)
    if "contact" in config.sections:
        total += contact_precision.contact_task_count(config, integrators, adaptive)
    if "stability" in config.sections:
        total += stability.preset_task_count(config, integrators)
        total += stability.hard_task_count(config, integrators)
        total += (len(config.damping_dts) + 1) if "implicit-euler" in integrators else 0
    if "scaling" in config.sections:
        total += scaling.scaling_task_count(config, integrators)
    progress = Progress(total, stream=progress_stream, enabled=show_progress)
    progress.show("warming up (compiled kernels)")
    warm_up(integrators, adaptive)
    results = {"pinning": pinning, "skipped": skipped}

    if "work-precision" in config.sections:
        wp = work_precision.run_smooth(config, integrators, progress, cache_dir, adaptive)
        results["work_precision"] = wp
        report.write_csv(out_dir / "work_precision.csv", wp["rows"])
        plots.work_precision_plot(
            wp["rows"], out_dir / "work_precision.png",
            f"Work-precision: free preset, n = {config.wp_n}, {config.wp_duration:g} s "
            f"(ours solid, solve_ivp dashed)")

    if "contact" in config.sections:
        ct = contact_precision.run_contact(config, integrators, progress, adaptive)
        results["contact"] = ct
        report.write_csv(out_dir / "contact_precision.csv", ct["rows"])
        plots.contact_precision_plot(ct["rows"], ct["orders"], out_dir / "contact_precision.png",
                                     f"Contact work-precision: tilted drop, n = {config.contact_n}, "
                                     f"{config.contact_duration:g} s")

    if "stability" in config.sections:
        st = {"presets": stability.run_presets(config, integrators, progress),
              "hard": stability.run_hard_cases(config, integrators, progress)}
        report.write_csv(out_dir / "stability_presets.csv", st["presets"])
        report.write_csv(out_dir / "stability_hard_cases.csv", st["hard"])
        plots.stability_heatmap(st["hard"], out_dir / "stability_heatmap.png", config.hard_n)
        implicit_rows = [r for r in st["presets"] + st["hard"] if r["integrator"] == "implicit-euler"]
        st["implicit_ok"] = all(r["bound"] == ">=" for r in implicit_rows) if implicit_rows else None
        if "implicit-euler" in integrators:
            st["damping"] = stability.run_implicit_damping(config, progress)
            report.write_csv(out_dir / "implicit_damping.csv", [
                {"integrator": c["integrator"], "dt": c["dt"], "t": t, "total_energy": e}
                for c in st["damping"] for t, e in zip(c["t"], c["energy"])])
            plots.implicit_damping_plot(st["damping"], out_dir / "implicit_damping.png",
                                        config.damping_n)
        results["stability"] = st

    if "scaling" in config.sections:
        sc = scaling.run_scaling(config, integrators, progress)
        results["scaling"] = sc
        report.write_csv(out_dir / "scaling.csv", sc["rows"])
        report.write_csv(out_dir / "scaling_scenes.csv", sc["scenes"])
        plots.scaling_plot(sc["rows"], sc["exponents"], out_dir / "scaling.png")

    progress.close()
    results["wall_seconds"] = time.perf_counter() - start
    results["load_average_end"] = load_average()
    results["max_load"] = progress.max_load
    results["shared_machine"] = bool(progress.max_load > SHARED_LOAD)
    results["report"] = report.write_report(out_dir, results, config, machine, command)
    results["machine"] = machine
    return results
