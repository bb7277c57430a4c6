"""The bench's PNG figures (matplotlib with the Agg backend: no display, no Qt)."""
from __future__ import annotations

import math

import numpy as np

from ..fileio import atomic_path


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _grid_and_legend(ax, which="both"):
    ax.grid(True, which=which, alpha=0.3)
    ax.legend(fontsize=8)


def _save(plt, fig, path):
    fig.tight_layout()
    with atomic_path(path) as temp:  # matplotlib takes the format from the kept suffix
        fig.savefig(temp, dpi=110)
    plt.close(fig)


STYLE = {"explicit-euler": "o-", "midpoint": "s-", "rk4": "^-", "implicit-euler": "D-",
         "dopri5": "*-", "dop853": "P-",
         "RK45": "o--", "DOP853": "^--", "Radau": "s--", "BDF": "v--", "LSODA": "x--"}


def work_precision_plot(rows, path, title):
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for m in methods:
        # in sweep order (largest dt or rtol first), so a line follows its sweep
        pts = [(r["cost_s_per_s"], r["error"]) for r in
               sorted(rows, key=lambda r: -float(r["parameter"])) if r["method"] == m
               and r["status"] == "ok" and np.isfinite(r["error"]) and r["error"] > 0]
        if not pts:
            continue
        family = next(r["family"] for r in rows if r["method"] == m)
        adaptive = any(r.get("adaptive") for r in rows if r["method"] == m)
        label = (f"{m} (adaptive, rtol)" if adaptive else m) if family == "ours" else f"solve_ivp {m}"
        ax.loglog([p[0] for p in pts], [p[1] for p in pts], STYLE.get(m, "o-"), label=label,
                  ms=7 if adaptive else 4, lw=2.2 if adaptive else 1.4 if family == "ours" else 1.0)
    ax.set_xlabel("cost: CPU seconds per simulated second (one thread)")
    ax.set_ylabel("RMS position error at final time / edge length")
    ax.set_title(title, fontsize=10)
    _grid_and_legend(ax)
    _save(plt, fig, path)


def contact_precision_plot(rows, orders, path, title):
    """Error against cost (left) and against dt (right), one line per integrator."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    for m in dict.fromkeys(r["method"] for r in rows):
        pts = sorted((r["dt"], r["cost_s_per_s"], r["error"]) for r in rows if r["method"] == m
                     and r["status"] == "ok" and np.isfinite(r["error"]) and r["error"] > 0)
        if not pts:
            continue
        label = (f"{m} (observed order {orders[m]:.2f})" if m in orders
                 else f"{m} (adaptive, rtol; x = mean step)")
        axes[0].loglog([p[1] for p in pts], [p[2] for p in pts], STYLE.get(m, "o-"), ms=4, label=label)
        axes[1].loglog([p[0] for p in pts], [p[2] for p in pts], STYLE.get(m, "o-"), ms=4, label=label)
    axes[0].set_xlabel("cost: CPU seconds per simulated second (one thread)")
    axes[1].set_xlabel("dt, s")
    from matplotlib.ticker import NullFormatter

    for ax in axes:
        ax.set_ylabel("RMS position error at final time / edge length")
        ax.xaxis.set_minor_formatter(NullFormatter())  # a cost range under a decade crowds them
        _grid_and_legend(ax)
    fig.suptitle(title, fontsize=10)
    _save(plt, fig, path)


def stability_heatmap(rows, path, n):
    plt = _pyplot()
    names = list(dict.fromkeys(r["integrator"] for r in rows))
    ks = sorted(set(r["stiffness"] for r in rows))
    ds = sorted(set(r["damping"] for r in rows))
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 4.0), squeeze=False,
                             sharey=True)
    values = [r["measured"] for r in rows if np.isfinite(r["measured"]) and r["measured"] > 0]
    vmin, vmax = (math.log10(min(values)), math.log10(max(values))) if values else (-5, -1)
    image = None
    for ax, name in zip(axes[0], names):
        grid = np.full((len(ks), len(ds)), np.nan)
        for r in rows:
            if r["integrator"] == name and r["measured"] > 0:
                grid[ks.index(r["stiffness"]), ds.index(r["damping"])] = math.log10(r["measured"])
        image = ax.imshow(grid, origin="lower", cmap="viridis", vmin=vmin, vmax=vmax, aspect="auto")
        for r in rows:
            if r["integrator"] != name:
                continue
            i, j = ks.index(r["stiffness"]), ds.index(r["damping"])
            pred = r["predicted"]
            measured = r["measured"]
            text = f"{r['bound']}{measured:.2g}" if measured == measured else "none stable"
            text += "\npred " + (f"{pred:.2g}" if np.isfinite(pred) else "none")
            ax.text(j, i, text, ha="center", va="center", fontsize=7,
                    color="white" if measured == measured else "black")
        ax.set_xticks(range(len(ds)), [f"{d:g}" for d in ds])
        ax.set_yticks(range(len(ks)), [f"{k:.0e}" for k in ks])
        ax.set_xlabel("D, N s/m")
        ax.set_title(name, fontsize=9)
    axes[0][0].set_ylabel("K, N/m")
    if image is not None:
        fig.colorbar(image, ax=axes[0].tolist(), label="log10 largest stable dt (s)", shrink=0.8)
    fig.suptitle(f"Largest stable dt, plane preset with n = {n} (measured / predicted)", fontsize=10)
    with atomic_path(path) as temp:
        fig.savefig(temp, dpi=110, bbox_inches="tight")
    plt.close(fig)


def implicit_damping_plot(curves, path, n):
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for c in curves:
        e0 = c["energy"][0]
        label = f"{c['integrator']} dt = {c['dt']:g} s"
        if c["status"] != "ok":
            label += " (diverged)"
        ax.plot(c["t"], c["energy"] / e0, "-" if c["integrator"] == "implicit-euler" else "k:",
                label=label)
    ax.set_xlabel("t, s")
    ax.set_ylabel("total energy / initial")
    ax.set_title(f"Implicit Euler's numerical damping: free preset, D = 0, n = {n}", fontsize=10)
    _grid_and_legend(ax, which="major")
    _save(plt, fig, path)


def scaling_plot(rows, exponents, path):
    plt = _pyplot()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.5))
    for name in dict.fromkeys(r["integrator"] for r in rows):
        mine = sorted((r["particles"], r["ms_per_step"], r["peak_memory_mb"]) for r in rows
                      if r["integrator"] == name)
        ax.loglog([m[0] for m in mine], [m[1] for m in mine], STYLE.get(name, "o-"), ms=4,
                  label=f"{name}: ~N^{exponents.get(name, float('nan')):.2f}")
        bx.loglog([m[0] for m in mine], [m[2] for m in mine], STYLE.get(name, "o-"), ms=4, label=name)
    ax.set_xlabel("particles N")
    ax.set_ylabel("ms per step (dt = 1 ms, plane preset)")
    ax.set_title("Cost per step (exponent fitted on N >= 500)", fontsize=10)
    bx.set_xlabel("particles N")
    bx.set_ylabel("peak traced memory, MB")
    bx.set_title("Peak memory: model + simulation + 2 steps (tracemalloc)", fontsize=10)
    for a in (ax, bx):
        _grid_and_legend(a)
    _save(plt, fig, path)
