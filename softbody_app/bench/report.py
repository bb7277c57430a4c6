"""CSV files and report.md from the bench results (plain data in, files out)."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from ..fileio import atomic_path, write_text_atomic
from .cost_curves import NOT_REACHED, UPPER_BOUND, cost_at_error, ratio_rows

#: the work-precision table's error levels (RMS position error over the edge length)
ERROR_LEVELS = tuple(10.0 ** -k for k in range(2, 9))
EXPECTED_ORDER = {"explicit-euler": 1, "midpoint": 2, "rk4": 4, "implicit-euler": 1}


def write_csv(path: Path, rows: list[dict]):
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with atomic_path(path) as temp, open(temp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: _plain(v) for k, v in r.items()})


def _plain(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def fmt(x, digits=3) -> str:
    if x is None or x == "" or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:.{digits}g}"


def cheapest(rows, level, family=None):
    """The cheapest measured run (row) with error <= level, or None."""
    ok = [r for r in rows if r["status"] == "ok" and np.isfinite(r["error"]) and r["error"] <= level
          and (family is None or r["family"] == family)]
    return min(ok, key=lambda r: r["cost_s_per_s"]) if ok else None


def run_name(r) -> str:
    if r is None:
        return "none reached it"
    if r["family"] == "scipy":
        return f"solve_ivp {r['method']} (rtol {r['parameter']:.0e})"
    if r.get("adaptive"):
        return f"{r['method']} (rtol {r['parameter']:.0e})"
    return f"{r['method']} (dt {r['parameter']:.3g} s)"


def _curve_cell(best, prefix="") -> str:
    if best is None:
        return "none reached it"
    bound = "≤ " if best["how"] == UPPER_BOUND else ""
    return f"{prefix}{best['method']}, {bound}{fmt(best['cost'])}"


def level_table(rows) -> list[str]:
    """Per error level: the cheapest measured run, and each family's cheapest cost read off
    its methods' cost-against-error curves (``cost_curves``), with ours / SciPy's in CPU
    time (the cost) and in wall time."""
    out = ["| error level | cheapest measured run (CPU s per s) | our cheapest (interpolated CPU cost) | "
           "SciPy's cheapest (interpolated CPU cost) | ours / SciPy, CPU | ours / SciPy, wall |",
           "|---|---|---|---|---|---|"]
    walls = ratio_rows(rows, ERROR_LEVELS, "wall_cost_s_per_s")
    for row, wall in zip(ratio_rows(rows, ERROR_LEVELS), walls):
        best = cheapest(rows, row["level"])
        measured = f"{run_name(best)}, {fmt(best['cost_s_per_s'])}" if best else "none reached it"
        out.append(f"| {row['level']:.0e} | {measured} | {_curve_cell(row['ours'])} | "
                   f"{_curve_cell(row['scipy'], 'solve_ivp ')} | {_ratio_cell(row)} | "
                   f"{_ratio_cell(wall)} |")
    return out


def evaluations_table(rows) -> list[str]:
    """Per error level: the right-hand-side evaluations our cheapest and SciPy's cheapest need
    (counts, which no load on the host changes), and ours / SciPy's."""
    out = ["| error level | our fewest (interpolated evaluations) | SciPy's fewest (interpolated evaluations) | "
           "ours / SciPy evaluations |", "|---|---|---|---|"]
    for row in ratio_rows(rows, ERROR_LEVELS, "rhs_evaluations"):
        out.append(f"| {row['level']:.0e} | {_curve_cell(row['ours'])} | "
                   f"{_curve_cell(row['scipy'], 'solve_ivp ')} | {_ratio_cell(row)} |")
    return out


def _ratio_cell(row) -> str:
    bound = any(b and b["how"] == UPPER_BOUND for b in (row["ours"], row["scipy"]))
    return fmt(row["ratio"]) + (" (bound)" if bound and math.isfinite(row["ratio"]) else "")


def adaptive_table(rows) -> list[str]:
    """The adaptive runs: requested rtol against the achieved error, with their work."""
    mine = [r for r in rows if r.get("adaptive")]
    out = ["| integrator | rtol | atol | error / edge | error / rtol | accepted steps | rejected | "
           "rhs evaluations | cost (s per s) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(mine, key=lambda r: (r["method"], -r["parameter"])):
        ratio = r["error"] / r["parameter"] if r["status"] == "ok" else float("nan")
        out.append(f"| {r['method']} | {r['parameter']:.0e} | {fmt(r['atol'], 2)} | "
                   f"{fmt(r['error'], 2)} | {fmt(ratio, 2)} | {r['steps']} | {r['rejected_steps']} | "
                   f"{r['rhs_evaluations']} | {fmt(r['cost_s_per_s'])} |")
    return out


def _adaptive_text(rows, config) -> str:
    names = list(dict.fromkeys(r["method"] for r in rows if r.get("adaptive")))
    if not names:
        return "No adaptive integrator in the core: none was run."
    return (f"Adaptive ({', '.join(names)}): rtol from {max(config.wp_adaptive_tolerances):.0e} to "
            f"{min(config.wp_adaptive_tolerances):.0e}, atol = rtol x the edge length (in m for "
            "positions and m/s for velocities), first trial step and upper bound the whole run "
            f"({config.wp_duration:g} s: one frame, as solve_ivp's t_eval); stages on the same "
            "compiled forces as the fixed-step methods.")


def _shift_text(rows, config) -> str:
    shifted = list(dict.fromkeys(r["method"] for r in rows if r.get("sweep_shifted")))
    if not shifted:
        return "every sweep fitted the step budget."
    limits = ", ".join(f"{m} {fmt(next(r['predicted_limit'] for r in rows if r['method'] == m))} s"
                       for m in shifted)
    return (f"the predicted limits of {limits} (growth bounds: these methods are not strictly "
            f"stable for an undamped oscillation) are too small to sweep within {config.max_steps} "
            "steps, so those sweeps are shifted up to end at that budget and their larger dts lie "
            "above the limit.")


def stability_preset_table(rows) -> list[str]:
    out = ["| preset | integrator | predicted limit (s) | measured largest stable dt (s) | first unstable dt tried (s) | measured / predicted | why that failed |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['preset']} | {r['integrator']} | {fmt(r['predicted'])} | "
                   f"{r['bound']}{fmt(r['measured'])} | {fmt(r['unstable_at'])} | {fmt(r['ratio'])} | {r['failure'] or '—'} |")
    return out


#: s: a failure this close to the first contact (before, or after up to the later bound)
#: counts as set by the impact rather than by the free body's fastest mode
IMPACT_WINDOW = (-0.05, 0.25)


def at_impact(r) -> bool:
    t, tc = r.get("failure_time", float("nan")), r.get("first_contact_time", float("inf"))
    return bool(np.isfinite(t) and np.isfinite(tc) and IMPACT_WINDOW[0] <= t - tc <= IMPACT_WINDOW[1])


def hard_case_table(rows) -> list[str]:
    names = list(dict.fromkeys(r["integrator"] for r in rows))
    out = ["| K (N/m) | D (N s/m) | fastest mode λ (1/s) | " +
           " | ".join(f"{n} measured / predicted (s)" for n in names) + " |",
           "|---|---|---|" + "---|" * len(names)]
    keys = list(dict.fromkeys((r["stiffness"], r["damping"]) for r in rows))
    for k, d in keys:
        cells = []
        lam = ""
        for n in names:
            r = next(x for x in rows if x["stiffness"] == k and x["damping"] == d and x["integrator"] == n)
            lam = complex(r["eigenvalue_re"], r["eigenvalue_im"])
            mark = "*" if at_impact(r) else ""
            cells.append(f"{r['bound']}{fmt(r['measured'], 2)}{mark} / {fmt(r['predicted'], 2)}")
        lam_text = f"{lam.real:.4g} {'+' if lam.imag >= 0 else '-'} {abs(lam.imag):.4g}i"
        out.append(f"| {k:g} | {d:g} | {lam_text} | " + " | ".join(cells) + " |")
    return out


def contact_table(ct) -> list[str]:
    """One row per integrator: its sweep's dts, errors and costs, and the observed order."""
    out = ["| integrator | observed order | dt (s) | error / edge | cost (s per s) |", "|---|---|---|---|---|"]
    for name, p in ct["orders"].items():
        rows = sorted((r for r in ct["rows"] if r["method"] == name and not r.get("adaptive")),
                      key=lambda r: -r["dt"])
        out.append(f"| {name} | {fmt(p)} | {', '.join(fmt(r['dt'], 3) for r in rows)} | "
                   f"{', '.join(fmt(r['error'], 2) for r in rows)} | "
                   f"{', '.join(fmt(r['cost_s_per_s'], 2) for r in rows)} |")
    return out


def contact_section(ct, config) -> list[str]:
    ref = ct["reference"]
    lines = ["## Contact work-precision", "",
             f"A drop with impact, bounce and sliding friction: the plane preset's cube (n = "
             f"{config.contact_n}, tilted 30 degrees about (1, 0, 1)), its lowest corner 0.85 m above "
             "the plane, thrown sideways at 2 m/s; it lands on a corner at about 0.42 s at 4.1 m/s, "
             f"bounces, rocks onto its face and slides, {config.contact_duration:g} s in all. Error: RMS "
             "particle position error at the final time over the edge length, against a converged "
             f"reference ({ref['method']} at dt = {ref['dt']:.3g} s; {ref['check']} is "
             f"{fmt(ref['check_error'], 2)} of the edge from it). Cost: CPU seconds per simulated "
             "second on one thread, the minimum over repeats. Observed order: slope over each sweep's three smallest dts "
             "(impacts and stick-slip changes that land a step earlier or later make the coarse "
             "end irregular). Contact is part of every stage's right-hand side and impacts are "
             "resolved at the end of the step with no contact band (docs/contact.md), so every "
             "explicit method converges at first order to one solution.", "",
             "![contact work-precision](contact_precision.png)", ""]
    lines += contact_table(ct)
    if any(r.get("adaptive") for r in ct["rows"]):
        lines += ["", "Adaptive runs of the same drop (atol = rtol x the edge length; mean step = "
                  "duration / accepted steps), each against the cheapest fixed-step explicit method "
                  "at the same error, its cost read off that method's curve as in the smooth case:",
                  ""] + contact_adaptive_table(ct["rows"])
    return lines + ["", "All runs: `contact_precision.csv`.", ""]


#: the fixed-step explicit methods an adaptive contact run is compared with
EXPLICIT_FIXED = ("explicit-euler", "midpoint", "rk4")


def best_fixed_explicit(rows, level):
    """The fixed-step explicit method reaching ``level`` cheapest: (method, cost, how) or None."""
    best = None
    for method in EXPLICIT_FIXED:
        pts = [(r["cost_s_per_s"], r["error"]) for r in rows
               if r["method"] == method and r["status"] == "ok" and not r.get("adaptive")]
        cost, how = cost_at_error(pts, level)
        if how != NOT_REACHED and (best is None or cost < best[1]):
            best = (method, cost, how)
    return best


#: fixed-step runs within this factor of the least error count as equally fine
FINEST_TIE = 1.1


def finest_fixed_explicit(rows):
    """The fixed-step explicit run of least error (a row; of those within FINEST_TIE of it,
    the cheapest: midpoint and rk4 end their sweeps at the same error), or None."""
    ok = [r for r in rows if r["method"] in EXPLICIT_FIXED and r["status"] == "ok"
          and not r.get("adaptive") and np.isfinite(r["error"])]
    if not ok:
        return None
    least = min(r["error"] for r in ok)
    return min((r for r in ok if r["error"] <= FINEST_TIE * least), key=lambda r: r["cost_s_per_s"])


def contact_adaptive_table(rows) -> list[str]:
    out = ["| integrator | rtol | error / edge | accepted steps | rejected | mean step (s) | "
           "cost (s per s) | best fixed-step explicit at that error | adaptive / fixed cost | "
           "adaptive cheaper |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted((r for r in rows if r.get("adaptive")), key=lambda r: (r["method"], -r["rtol"])):
        best = best_fixed_explicit(rows, r["error"]) if r["status"] == "ok" else None
        finest = finest_fixed_explicit(rows) if r["status"] == "ok" else None
        if best is None and finest is not None:
            # below every fixed-step run's error: cheaper than the finest one is better on both
            fixed = (f"none reached it (finest: {finest['method']} dt {fmt(finest['dt'], 3)} s, "
                     f"{fmt(finest['error'], 2)} for {fmt(finest['cost_s_per_s'])})")
            ratio = r["cost_s_per_s"] / finest["cost_s_per_s"]
            verdict = "yes, and more accurate than the finest" if ratio < 1 else "—"
        elif best is None:
            fixed, ratio, verdict = "none reached it", float("nan"), "—"
        else:
            bound = "≤ " if best[2] == UPPER_BOUND else ""
            fixed, ratio = f"{best[0]}, {bound}{fmt(best[1])}", r["cost_s_per_s"] / best[1]
            verdict = "yes" if ratio < 1 else "no"
        out.append(f"| {r['method']} | {r['rtol']:.0e} | {fmt(r['error'], 2)} | {r['steps']} | "
                   f"{r['rejected_steps']} | {fmt(r['dt'], 2)} | {fmt(r['cost_s_per_s'])} | {fixed} | "
                   f"{fmt(ratio)} | {verdict} |")
    return out


def scenes_table(rows, names) -> list[str]:
    """The scaling section's several-body scenes: ms per step (peak MB) and the ratio to one
    cube of the same n (issue 22's bound: two cubes in contact at most 2.5x one cube)."""
    lines = ["### Several bodies", "",
             "The same timing on scenes of several bodies, placed at rest a few mm above their "
             "support (in contact with the plane and each other once timed); x one cube: ms per "
             "step over the cube row of the same n above.", "",
             "| scene | particles | springs | " + " | ".join(f"{n} ms/step (MB), x one cube" for n in names)
             + " |", "|---|---|---|" + "---|" * len(names)]
    for label in dict.fromkeys(r["scene"] for r in rows):
        mine = {r["integrator"]: r for r in rows if r["scene"] == label}
        first = next(iter(mine.values()))

        def cell(r):
            ratio = "" if r["ratio_to_one_cube"] is None else f", {fmt(r['ratio_to_one_cube'])}x"
            return f"{fmt(r['ms_per_step'])} ({fmt(r['peak_memory_mb'])}){ratio}"

        lines.append(f"| {label} | {first['particles']} | {first['springs']} | "
                     + " | ".join(cell(mine[x]) if x in mine else "—" for x in names) + " |")
    return lines + [""]


def write_report(out_dir: Path, results: dict, config, machine: dict, command: str) -> Path:
    out_dir = Path(out_dir)
    lines = [f"# softbody bench report ({config.name} run)", "",
             f"Command: `{command}`  ", f"Date: {machine['date']}  ",
             f"Total wall time: {results['wall_seconds'] / 60:.1f} min", ""]
    lines += ["## Machine", "",
              f"- CPU: {machine['cpu']}, {machine['cores']} cores ({machine['usable_cores_at_start']} usable)",
              f"- Python {machine['python']}, numpy {machine['numpy']}, scipy {machine['scipy']}, "
              f"numba {machine['numba']}; BLAS: {machine['blas']}",
              f"- Platform: {machine['platform']}",
              f"- Timing: {results['pinning']}",
              f"- Load average (1, 5, 15 min) at start: {machine['load_average']}; at end: "
              f"{results['load_average_end']}"]
    if results.get("shared_machine"):
        lines.append("- **The machine was shared**: other work ran alongside this bench (load above "
                     "one core), so absolute costs are noisier and somewhat pessimistic; "
                     "ratios between methods measured close together in time are more reliable.")
    lines.append("")

    wp = results.get("work_precision")
    if wp:
        scene = wp["scene"]
        ref = wp["reference"]
        lines += ["## Work-precision (smooth case)", "",
                  f"The `free` preset (no terrain, no gravity, undamped, spinning) with n = {scene.body.n} "
                  f"({scene.body.n ** 3} particles), {config.wp_duration:g} s. Reference: "
                  f"`solve_ivp(DOP853, rtol=1e-11, atol=1e-12)` on the same right-hand side "
                  f"({ref['nfev']} evaluations, {ref['wall_seconds']:.1f} s; "
                  f"{'read from the cache' if ref['cached'] else 'computed and cached'} at `{ref['file']}`). "
                  "Error: RMS particle position error at the final time divided by the edge length. "
                  "Cost: CPU seconds of this process per simulated second on one thread "
                  "(`time.process_time`), the minimum over repeats until they add up to 1 s of CPU "
                  f"or {config.repeats} runs; wall seconds, timed the same way, are in the CSV and "
                  "the wall ratio column. Our dt sweeps start at each method's "
                  f"predicted stability limit and halve; {_shift_text(wp['rows'], config)} Implicit "
                  f"Euler has no limit and starts at {config.wp_implicit_start_dt:g} s; it runs with a "
                  f"Newton tolerance of {scene.solver.newton_tolerance:g} m/s, so that Newton's error "
                  "stays below the method's at every dt (at the default 1e-4 m/s it sets the error of "
                  "dts below about 0.3 ms). "
                  "solve_ivp: rtol as listed, atol = rtol/100; Radau and BDF get the analytic sparse "
                  "Jacobian; LSODA takes no sparse Jacobian (it runs non-stiff Adams here). "
                  f"A solve_ivp run over {config.run_budget:g} CPU s is abandoned. "
                  + _adaptive_text(wp["rows"], config), "",
                  "![work-precision](work_precision.png)", "",
                  "Cost at each error level: each method's cost read off its cost-against-error "
                  "curve, linear in log cost against log error between the cheapest run at or below "
                  "the level and the cheaper run before it (never extrapolated; '≤' is a level the "
                  "method's cheapest run already meets, so its cost there is an upper bound); ours "
                  "is the cheapest of our methods (fixed-step and adaptive), SciPy's the cheapest of "
                  "the solve_ivp methods, both from this run.", "",
                  "Right-hand-side evaluations to reach each error level (counts repeat exactly and "
                  "no load on the host changes them; each family's fewest, read off the curves of "
                  "evaluations against error the same way):", ""]
        lines += evaluations_table(wp["rows"])
        lines += ["", "CPU time to reach each error level:", ""]
        lines += level_table(wp["rows"])
        if any(r.get("adaptive") for r in wp["rows"]):
            lines += ["", "The adaptive runs: achieved error against the requested tolerance.", ""]
            lines += adaptive_table(wp["rows"])
        lines += ["", "Observed order in the smooth case (slope of log error against log dt over the "
                  "three smallest dts above the reference's accuracy):", "",
                  "| integrator | observed order | classical order |", "|---|---|---|"]
        for name, p in wp["orders"].items():
            lines.append(f"| {name} | {fmt(p)} | {EXPECTED_ORDER.get(name, '?')} |")
        lines += ["", "All runs: `work_precision.csv` (rhs evaluations, Newton and CG iterations, "
                  "Jacobian evaluations and LU decompositions per run).", ""]
    ct = results.get("contact")
    if ct:
        lines += contact_section(ct, config)
    st = results.get("stability")
    if st:
        lines += ["## Stability", "",
                  f"A run of {config.stab_duration:g} s is stable when it stays finite, its total "
                  f"energy never exceeds the initial total by more than {config.energy_tolerance:g} "
                  "of the energy scale (max of |E|, kinetic + spring, M |g| L), and no particle "
                  "penetrates deeper than the contact tolerance. Bisection from the predicted limit "
                  f"to a relative precision of {config.stab_precision:g}, never below dt = "
                  f"{config.stab_duration / config.stab_max_steps:.2g} s ('<' means even that failed, "
                  "'>=' that the largest dt tried was stable). Implicit Euler has no limit: it is run at "
                  f"dt = {', '.join(f'{d:g}' for d in config.implicit_ladder)} s. Predicted = the core's "
                  "`stable_dt_limit` from the fastest mode of the rest-pose linearisation (for an "
                  "undamped mode under explicit Euler or midpoint it is a growth bound).", "",
                  f"### Presets (n = {config.stab_n})", ""]
        lines += stability_preset_table(st["presets"])
        lines += ["", f"### Hard cases: plane preset, n = {config.hard_n} (a smaller body, for speed)", "",
                  "![stability heat map](stability_heatmap.png)", ""]
        lines += hard_case_table(st["hard"])
        impact = [r for r in st["hard"] if at_impact(r)]
        tc = st["hard"][0].get("first_contact_time", float("nan")) if st["hard"] else float("nan")
        lines += ["", f"\\* the first unstable dt failed at the first impact (the cube reaches the "
                  f"plane at t = {fmt(tc)} s in free fall): {len(impact)} of "
                  f"{sum(1 for r in st['hard'] if r['failure'])} failures. There the end-of-step "
                  "contact response with stiff springs, not the free body's fastest mode, sets the "
                  "limit, which is why measured limits can fall far below the predicted ones."]
        if st.get("implicit_ok") is not None:
            lines += ["", f"Implicit Euler stable at every dt tried: **{'yes' if st['implicit_ok'] else 'no'}**."]
        lines.append("")
        if st.get("damping"):
            lines += ["### Implicit Euler's numerical damping", "",
                      f"The free preset (D = 0, no contact, no gravity) with n = {config.damping_n}, "
                      f"{config.damping_duration:g} s: the exact solution keeps its energy; implicit "
                      "Euler buys its stability with lost energy, more the larger dt.", "",
                      "![implicit damping](implicit_damping.png)", "",
                      "| integrator | dt (s) | energy at end / initial |", "|---|---|---|"]
            for c in st["damping"]:
                lines.append(f"| {c['integrator']} | {c['dt']:g} | {fmt(c['energy'][-1] / c['energy'][0], 4)}"
                             f"{'' if c['status'] == 'ok' else ' (diverged)'} |")
            lines.append("")
    sc = results.get("scaling")
    if sc:
        names = list(dict.fromkeys(r["integrator"] for r in sc["rows"]))
        lines += ["## Scaling", "",
                  "Plane preset with the cube placed flat and at rest 5 mm above the plane (so every "
                  "integrator is timed in contact), dt = 1 ms, median ms per step over about "
                  f"{config.scaling_seconds:g} s of stepping; peak memory = tracemalloc peak (Python "
                  "and numpy allocations, not numba's or SuperLU's internals) of building the model "
                  "and taking two steps. Exponent: least-squares slope of log(ms) on log(N) for N >= 500.", "",
                  "![scaling](scaling.png)", "",
                  "| n | particles | springs | " + " | ".join(f"{n} ms/step (MB)" for n in names) + " |",
                  "|---|---|---|" + "---|" * len(names)]
        for n in dict.fromkeys(r["n"] for r in sc["rows"]):
            mine = {r["integrator"]: r for r in sc["rows"] if r["n"] == n}
            first = next(iter(mine.values()))
            lines.append(f"| {n} | {first['particles']} | {first['springs']} | " +
                         " | ".join(f"{fmt(mine[x]['ms_per_step'])} ({fmt(mine[x]['peak_memory_mb'])})"
                                    if x in mine else "—" for x in names) + " |")
        lines += ["", "Fitted exponent (ms per step ∝ N^p): " +
                  ", ".join(f"{n} p = {fmt(sc['exponents'][n])}" for n in names), ""]
        if sc.get("scenes"):
            lines += scenes_table(sc["scenes"], names)
    if results.get("skipped"):
        lines += ["## Not run", ""] + [f"- {s}" for s in results["skipped"]] + [""]
    path = out_dir / "report.md"
    write_text_atomic(path, "\n".join(lines))
    if st:
        table = ["# Stability (from report.md)", ""] + stability_preset_table(st["presets"]) + [""] + \
            hard_case_table(st["hard"])
        write_text_atomic(out_dir / "stability.md", "\n".join(table) + "\n")
    write_text_atomic(out_dir / "machine.json", json.dumps(machine, indent=2))
    return path
