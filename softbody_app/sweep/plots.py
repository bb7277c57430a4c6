"""The sweep's figures: a heat map for two varied keys, a line plot for one (matplotlib, Agg)."""
from __future__ import annotations

import math

import numpy as np

STATUS_CODES = {"ok": 0, "diverged": 1, "error": 2}
STATUS_COLOURS = ("#4caf50", "#e53935", "#9e9e9e")


def _label(value) -> str:
    if isinstance(value, (list, tuple)):
        return ",".join(f"{c:g}" for c in value)
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _figure(figsize):
    from matplotlib.figure import Figure

    return Figure(figsize=figsize)  # no pyplot: no global backend, no display


def _metric_value(row, metric):
    value = row.get(metric)
    if row.get("status") == "error" or value is None:
        return math.nan
    return float(value)


def _norm(values):
    from matplotlib.colors import LogNorm, Normalize

    finite = values[np.isfinite(values)]
    if finite.size and finite.min() > 0 and finite.max() / finite.min() > 100:
        return LogNorm(finite.min(), finite.max())
    if finite.size:
        return Normalize(finite.min(), finite.max() if finite.max() > finite.min() else finite.min() + 1)
    return Normalize(0, 1)


def heat_map(rows, parameters, metric, path, title="") -> None:
    """Two panels over the grid of the first two parameters: stable/diverged/error, and ``metric``."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    p_row, p_col = parameters  # rows of the picture: the first --vary, columns: the second
    shape = (len(p_row.values), len(p_col.values))
    status = np.full(shape, np.nan)
    metric_grid = np.full(shape, np.nan)
    for row in rows:
        i, j = divmod(int(row["index"]), shape[1])
        status[i, j] = STATUS_CODES.get(row.get("status"), 2)
        metric_grid[i, j] = _metric_value(row, metric)
    fig = _figure((12, 5.2))
    ax_s, ax_m = fig.subplots(1, 2)
    ax_s.imshow(status, origin="lower", cmap=ListedColormap(STATUS_COLOURS), vmin=-0.5, vmax=2.5,
                aspect="auto", interpolation="nearest")
    ax_s.set_title("stable / diverged")
    ax_s.legend(handles=[Patch(color=c, label=s) for s, c in zip(STATUS_CODES, STATUS_COLOURS)],
                loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    norm = _norm(metric_grid)
    image = ax_m.imshow(np.ma.masked_invalid(metric_grid), origin="lower", cmap="viridis",
                        norm=norm, aspect="auto", interpolation="nearest")
    fig.colorbar(image, ax=ax_m, label=metric)
    ax_m.set_title(f"{metric} (diverged runs: up to the divergence; grey: no value)")
    ax_m.set_facecolor("#bdbdbd")
    annotate = shape[0] * shape[1] <= 144
    for ax in (ax_s, ax_m):
        ax.set_xticks(range(shape[1]), [_label(v) for v in p_col.values], rotation=45, ha="right",
                      fontsize=8)
        ax.set_yticks(range(shape[0]), [_label(v) for v in p_row.values], fontsize=8)
        ax.set_xlabel(p_col.name)
        ax.set_ylabel(p_row.name)
    if annotate:
        for row in rows:
            i, j = divmod(int(row["index"]), shape[1])
            if row.get("status") == "diverged" and row.get("diverged_at") is not None:
                ax_s.text(j, i, f"{row['diverged_at']:.2g} s", ha="center", va="center", fontsize=7)
            if math.isfinite(metric_grid[i, j]):
                bright = float(norm(metric_grid[i, j])) > 0.6  # viridis is yellow at the top
                ax_m.text(j, i, f"{metric_grid[i, j]:.2g}", ha="center", va="center", fontsize=7,
                          color="black" if bright else "white")
    fig.suptitle(title or f"softbody sweep: {p_row.name} x {p_col.name}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def line_plot(rows, parameter, metric, path, title="") -> None:
    """``metric`` against the one varied parameter; diverged points in red, failed ones marked."""
    fig = _figure((7.5, 5))
    ax = fig.subplots()
    values = list(parameter.values)
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    xs = values if numeric else list(range(len(values)))
    y = np.array([_metric_value(r, metric) for r in sorted(rows, key=lambda r: r["index"])])
    x = np.array([xs[int(r["index"])] for r in sorted(rows, key=lambda r: r["index"])], dtype=float)
    status = [r.get("status") for r in sorted(rows, key=lambda r: r["index"])]
    ok = np.array([s == "ok" for s in status])
    ax.plot(x[ok], y[ok], "o-", label="stable")
    bad = np.array([s == "diverged" for s in status])
    if bad.any():
        ax.plot(x[bad], y[bad], "x", color="#e53935", markersize=9, label="diverged (value at divergence)")
    failed = np.array([s == "error" for s in status])
    for xv in x[failed]:
        ax.axvline(xv, color="#9e9e9e", linestyle=":", label="failed")
    if numeric and min(values) > 0 and max(values) / min(values) > 50:
        ax.set_xscale("log")
    finite = y[np.isfinite(y)]
    if finite.size and finite.min() > 0 and finite.max() / finite.min() > 100:
        ax.set_yscale("log")
    else:  # values equal to 1e-16 would otherwise read as an offset and tiny differences
        ax.ticklabel_format(axis="y", useOffset=False)
    if not numeric:
        ax.set_xticks(xs, [_label(v) for v in values], rotation=30, ha="right")
    ax.set_xlabel(parameter.name)
    ax.set_ylabel(metric)
    ax.grid(True, alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    ax.legend(unique.values(), unique.keys(), fontsize=8)
    ax.set_title(title or f"softbody sweep: {metric} against {parameter.name}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
