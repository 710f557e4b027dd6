"""Designs side by side on a design problem's rides: every limit with its margin, in a table
and in words, and the time histories of the rides (acceleration, stroke, motor force, with the
limits drawn).

The inputs are `ambujax.design.final_check` / `check_design` results (one per design, same
problem) and the designs' vehicles; every limit, rating and margin is read from
`ambujax.design.CONSTRAINTS` and `ambujax.design.ride_limits`' rule (the r.m.s. force counts
on random roads only). Margins are ``1 − value / limit`` (`ambujax.report.fmt`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import _xla
from .. import params as P
from ..design import CONSTRAINTS, Problem
from ..simulation import status_word
from . import fmt


def worst_limits(problem: Problem, check: dict, params: P.Params, names) -> list[dict]:
    """Per limit (`CONSTRAINTS` order), the ride where design `check` comes closest to it (or
    beyond): ``{"name", "label", "unit", "limit", "value", "margin", "scenario", "failed"}``
    over the rides where the limit applies; ``failed`` lists rides that failed (no margins)."""
    per = check["per_scenario"]
    random = np.asarray(problem.batch.random, bool)
    status = np.asarray(per["status"])
    rows = []
    for j, c in enumerate(CONSTRAINTS):
        applies = [i for i in range(len(names)) if random[i] or not c.random_only]
        ok = [i for i in applies if status[i] == 0]
        row = {"name": c.name, "label": c.label, "unit": P.field_info(c.limit)["unit"],
               "limit": float(P.get_path(params, c.limit)), "value": None, "margin": None,
               "scenario": None, "failed": [names[i] for i in applies if status[i] != 0]}
        if ok:
            i = min(ok, key=lambda k: float(check["margins"][k, j]))
            row.update(value=float(per[c.metric][i]), margin=float(check["margins"][i, j]),
                       scenario=names[i])
        rows.append(row)
    return rows


def limits_table(designs: dict, required: float = 0.0) -> str:
    """Markdown table: per limit its rating and, for each design (``label -> worst_limits``
    rows, one column each), the value on the ride that comes closest to the limit, that ride
    and the margin; a margin below `required` (a fraction) is marked."""
    labels = list(designs)
    first = next(iter(designs.values()))
    lines = ["| limit | rating | " + " | ".join(f"{lb}: value, ride, {fmt.MARGIN}"
                                               for lb in labels) + " |",
             "|---|---:|" + "---|" * len(labels)]
    for j, r0 in enumerate(first):
        cells = [r0["label"], fmt.quantity(r0["limit"], r0["unit"])]
        for lb in labels:
            r = designs[lb][j]
            if r["margin"] is None:
                cells.append("failed ride" if r["failed"] else "—")
                continue
            mark = (" ⚠ **over**" if r["margin"] < 0 else " ⚠ short of the margin"
                    if r["margin"] < required else "")
            cells.append(f"{fmt.quantity(r['value'], r['unit'])} on {r['scenario']}: "
                         f"**{fmt.margin_pct(r['margin'])}**{mark}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def limits_words(label: str, rows: list[dict], required: float = 0.0) -> str:
    """One sentence on how design `label` meets the limits (`worst_limits` rows)."""
    failed = sorted({s for r in rows for s in r["failed"]})
    if failed:
        return (f"{label} **fails** on {', '.join(failed)} (the ride does not stay finite): it "
                "has no margins there.")
    over = [r for r in rows if r["margin"] is not None and r["margin"] < 0]
    if over:
        parts = [f"the {r['label']} on {r['scenario']} ({fmt.quantity(r['value'], r['unit'])} "
                 f"against {fmt.quantity(r['limit'], r['unit'])}, margin "
                 f"{fmt.margin_pct(r['margin'])})" for r in over]
        return f"{label} **breaks** {'; '.join(parts)}."
    tight = min((r for r in rows if r["margin"] is not None), key=lambda r: r["margin"])
    short = [r for r in rows if r["margin"] is not None and r["margin"] < required]
    text = (f"{label} keeps every limit; the closest is the {tight['label']} on "
            f"{tight['scenario']}: {fmt.quantity(tight['value'], tight['unit'])} of "
            f"{fmt.quantity(tight['limit'], tight['unit'])}, margin "
            f"{fmt.margin_pct(tight['margin'])}")
    if required:
        text += (f" (required: {fmt.margin_pct(required)})" if not short else
                 f", short of the required {fmt.margin_pct(required)} on "
                 f"{', '.join(r['label'] for r in short)}")
    return text + "."


def lower_but_broken(label: str, rows: list[dict], objective: float, best: float) -> str:
    """A sentence for a design (`worst_limits` rows, its `objective`) whose objective is below
    the optimized design's `best` only because it breaks a limit; "" otherwise."""
    over = [r for r in rows if r["margin"] is not None and r["margin"] < 0]
    if not over or not objective < best:
        return ""
    r = min(over, key=lambda r: r["margin"])
    return (f"{label} scores lower ({objective:.4g} against {best:.4g}) only by breaking the "
            f"limits — it would need {fmt.quantity(r['value'], r['unit'])} of "
            f"{r['label']} where the hardware allows {fmt.quantity(r['limit'], r['unit'])} — so "
            "it cannot be ridden on this hardware; the optimized design is the best found that "
            "keeps every limit.")


def comfort_table(problem: Problem, checks: dict, names) -> str:
    """Markdown table: per ride the non-isolated ambulance's a_w and each design's a_w with its
    cut against it (``label -> check``); failed rides named."""
    ref = np.asarray(problem.reference["a_w"])
    labels = list(checks)
    lines = ["| ride | non-isolated a_w (m/s²) | "
             + " | ".join(f"{lb}: a_w (m/s²) | a_w cut" for lb in labels) + " |",
             "|---|---:|" + "---:|---:|" * len(labels)]
    for i, name in enumerate(names):
        cells = [name, fmt.number(ref[i])]
        for lb in labels:
            per = checks[lb]["per_scenario"]
            if per["status"][i] != 0:
                cells += [f"failed ({status_word(per['status'][i])})", "—"]
            else:
                cells += [fmt.number(per["a_w"][i]), f"{per['reduction_a_w_pct'][i]:.1f} %"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


_RIDES = _xla.jit(lambda problem, params, controller, config:
                  problem.rides(params, controller, config))


def rides(problem: Problem, params: P.Params, controller, config: str = "isolated"):
    """The trajectories (leading axis: ride) of the vehicle `params` under `controller` on
    every ride of `problem`, compiled once per controller structure."""
    return _RIDES(problem, params, controller, config)


def time_history_figure(problem: Problem, trajectories: dict, names, path=None,
                        rides_shown=None, window: float = 4.0):
    """Acceleration, stroke and motor force against time on some of `problem`'s rides, one
    column per ride, for several designs (``label -> batched Trajectory``, e.g. from `rides`;
    a ``"non-isolated"`` entry is drawn in the acceleration row only).

    Rows: the pelvis's Wk-weighted vertical acceleration (m/s²); the AVI stroke of the unit
    that moves most (mm) with the stroke limit ±``motor.stroke_limit`` drawn; the commanded
    force of the motor that pushes hardest (N) with ±``motor.peak_force`` drawn. `rides_shown`:
    the ride indices (default: the nominal-load rides); a step or hump ride is shown over its
    first `window` seconds, a random road whole. **Returns** the `Figure` (written as PNG to
    `path` and closed when given)."""
    import matplotlib.pyplot as plt

    from .plots import save_figure

    base = problem.space.base
    stroke_lim = float(P.get_path(base, "motor.stroke_limit"))
    force_lim = float(P.get_path(base, "motor.peak_force"))
    if rides_shown is None:
        rides_shown = [i for i, n in enumerate(names) if "table5" not in n] or [0]
    random = np.asarray(problem.batch.random, bool)
    n = len(rides_shown)
    fig, ax = plt.subplots(3, n, figsize=(4.2 * n, 8), sharex="col", squeeze=False)
    styles = {}
    for k, label in enumerate(trajectories):
        styles[label] = (dict(color="0.55", lw=0.9) if label == "non-isolated"
                         else dict(color=f"C{k}", lw=1.1))
    for col, i in enumerate(rides_shown):
        for label, tr in trajectories.items():
            t = np.asarray(tr.t[i])
            keep = slice(None) if random[i] else t <= window
            t = t[keep]
            st = styles[label]
            ax[0, col].plot(t, np.asarray(tr.pelvis_wk[i])[keep], label=label, **st)
            if label == "non-isolated":
                continue
            s = np.asarray(tr.stroke[i])[keep]
            f = np.asarray(tr.force_cmd[i])[keep]
            ks, kf = np.argmax(np.max(np.abs(s), 0)), np.argmax(np.max(np.abs(f), 0))
            ax[1, col].plot(t, 1e3 * s[:, ks], label=label, **st)
            ax[2, col].plot(t, f[:, kf], label=label, **st)
        for row, lim, scale in ((1, stroke_lim, 1e3), (2, force_lim, 1.0)):
            for sign in (1, -1):
                ax[row, col].axhline(sign * scale * lim, color="C3", ls="--", lw=0.9,
                                     label="limit" if sign > 0 else None)
        ax[0, col].set_title(names[i])
        ax[2, col].set_xlabel("time (s)")
        for row in range(3):
            ax[row, col].grid(alpha=0.3)
    ax[0, 0].set_ylabel("pelvis acceleration, Wk (m/s²)")
    ax[1, 0].set_ylabel("AVI stroke, largest unit (mm)")
    ax[2, 0].set_ylabel("motor force command, largest (N)")
    h0, l0 = ax[0, 0].get_legend_handles_labels()
    h2, l2 = ax[2, 0].get_legend_handles_labels()
    seen = dict(zip(l0, h0)) | {lb: h for lb, h in zip(l2, h2) if lb == "limit"}
    fig.legend(list(seen.values()), list(seen.keys()), loc="lower center", ncol=len(seen),
               bbox_to_anchor=(0.5, -0.02), fontsize=9)
    fig.suptitle("Rides of the design problem: " + " against ".join(
        lb for lb in trajectories if lb != "non-isolated"))
    fig.tight_layout(rect=(0, 0.04, 1, 0.97))
    if path is not None:
        save_figure(fig, Path(path))
    return fig
