"""Pareto fronts of comfort against one hardware limit (`ambujax.analysis.pareto.limit_front`):
the figure and the Markdown table."""

from __future__ import annotations

import numpy as np

from ..analysis.pareto import LIMITS
from .plots import save_figure


def plot_front(points: list[dict], limit: str, path=None, ax=None, title=None):
    """Comfort (mean and worst a_w reduction, %) against the limit; infeasible points hollow."""
    import matplotlib.pyplot as plt

    _, _, scale, label = LIMITS[limit]
    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 4))
    else:
        fig = ax.figure
    x = np.array([p["limit"] for p in points]) * scale
    feas = np.array([p["feasible"] for p in points])
    for key, name, marker in (("mean_reduction_pct", "mean over scenarios", "o"),
                              ("worst_reduction_pct", "worst scenario", "s")):
        y = np.array([p[key] for p in points])
        order = np.argsort(x)
        ax.plot(x[order], y[order], "-", lw=1, color="0.6")
        ax.scatter(x[feas], y[feas], marker=marker, label=name, zorder=3)
        if np.any(~feas):
            ax.scatter(x[~feas], y[~feas], marker=marker, facecolors="none", edgecolors="r",
                       zorder=3, label=f"{name}: no feasible design")
    ax.set_xlabel(label)
    ax.set_ylabel("a_w reduction vs non-isolated (%)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    if path is not None:
        save_figure(fig, path)
    return fig


def front_table(points: list[dict], limit: str) -> str:
    """The front as a Markdown table."""
    _, unit, scale, label = LIMITS[limit]
    shown = "mm" if limit == "stroke" else unit
    rows = [f"| {label} | mean a_w reduction | worst a_w reduction | objective | peak command "
            "(N) | max stroke (mm) | all limits met | iterations |",
            "|---:|---:|---:|---:|---:|---:|---|---:|"]
    for p in sorted(points, key=lambda p: p["limit"]):
        rows.append(f"| {p['limit'] * scale:.4g} {shown} | {p['mean_reduction_pct']:.1f} % | "
                    f"{p['worst_reduction_pct']:.1f} % | {p['objective']:.4f} | "
                    f"{p['max_force_cmd']:.0f} | {p['max_stroke'] * 1e3:.1f} | "
                    f"{'yes' if p['feasible'] else 'no'} | {p['iterations']} |")
    return "\n".join(rows)
