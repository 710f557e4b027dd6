"""The optimizer's results: the design files, the convergence figure and the Markdown tables."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..analysis import robustness as R
from ..design import CONSTRAINT_NAMES, Problem, design_toml, final_check
from ..simulation import status_word


def scenario_table(problem: Problem, before: dict, after: dict, names) -> str:
    """Markdown table: the paper's design against the optimized one, per scenario."""
    lines = ["| scenario | design | a_w (m/s²) | a_w reduction | VDV (m/s^1.75) | max command (N) "
             "| max stroke (mm) | max speed (m/s) | r.m.s. force (N) | limits |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for i, name in enumerate(names):
        for label, res in (("paper", before), ("optimized", after)):
            ps = res["per_scenario"]
            ok = bool(np.all(res["constraints_true"][i] <= 0) and ps["status"][i] == 0)
            verdict = ("ok" if ok else "violated" if ps["status"][i] == 0
                       else f"FAILED RIDE ({status_word(ps['status'][i])})")
            lines.append(
                f"| {name} | {label} | {ps['a_w'][i]:.3f} | {ps['reduction_a_w_pct'][i]:.1f} % | "
                f"{ps['vdv'][i]:.3f} | {ps['max_force_cmd'][i]:.0f} | "
                f"{1e3 * ps['max_stroke'][i]:.1f} "
                f"| {ps['max_speed'][i]:.2f} | {ps['rms_force'][i]:.0f} | "
                f"{verdict} |")
    return "\n".join(lines)


def margins_table(problem: Problem, result: dict, names) -> str:
    """Markdown table of every true constraint's margin (fraction of its limit) per scenario,
    and the smooth maximum's gap to the true maximum."""
    lines = ["| scenario | force margin | stroke margin | speed margin | r.m.s. force margin "
             "| smooth-max gap (force, stroke, speed) |", "|---|---:|---:|---:|---:|---|"]
    m = result["margins"]
    gap = result["smooth_gap"]
    for i, name in enumerate(names):
        rms = "—" if not bool(problem.batch.random[i]) else f"{100 * m[i, 3]:.1f} %"
        lines.append(f"| {name} | {100 * m[i, 0]:.1f} % | {100 * m[i, 1]:.1f} % | "
                     f"{100 * m[i, 2]:.1f} % | {rms} | "
                     f"{', '.join(f'{100 * x:.2f} %' for x in gap[i])} |")
    return "\n".join(lines)


def convergence_figure(history, path=None, margin: float = 0.0):
    """The objective and the worst margin (``1 − value / limit``, %) of every accepted iterate
    of an optimizer run (`ambujax.analysis.optimize.Result.history`), against the iteration;
    the required `margin` (a fraction of the limit) is drawn, and the best iterate that met it
    (the run's answer) is marked.

    **Returns:** the matplotlib `Figure`; with `path` it is also written (PNG, atomically) and
    closed.
    """
    import matplotlib.pyplot as plt

    from .plots import save_figure

    hist = [r for r in history if r.get("accepted")]
    its = [r["iteration"] for r in hist]
    fig, ax = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    ax[0].plot(its, [r["objective"] for r in hist], label="iterate")
    ok = [r for r in hist if r.get("feasible")]
    if ok:
        best = min(ok, key=lambda r: r["objective"])
        ax[0].plot(best["iteration"], best["objective"], "o", color="C2",
                   label=f"answer: best iterate with every margin ≥ {100 * margin:g} %")
        ax[0].legend(fontsize=8)
    ax[0].set_ylabel("objective (-)")
    ax[0].set_title("Design optimization: objective and worst limit margin")
    ax[1].plot(its, [-100 * r["worst_constraint"] for r in hist], label="worst margin")
    ax[1].axhline(0.0, color="k", lw=0.8, label="limit")
    if margin:
        ax[1].axhline(100 * margin, color="C2", ls="--", lw=0.8, label="required margin")
    ax[1].set_ylabel("worst margin 1 − value/limit (%)")
    ax[1].set_xlabel("iteration")
    ax[1].legend(fontsize=8)
    for a in ax:
        a.grid(alpha=0.3)
    if path is not None:
        save_figure(fig, path)
    return fig


def _starts_text(rows) -> list:
    """The screened starts as Markdown lines (none without a screening)."""
    if not rows:
        return []
    md = ["## Starts screened", "",
          "The run started from the best of these designs: the feasible one with the lowest "
          "objective, or, if none was feasible, the least infeasible one.", "",
          "| start | objective | worst margin | every limit held | chosen |", "|---|---:|---:|---|---|"]
    for r in rows:
        margin = (f"{-100 * r['worst_constraint']:+.1f} %" if r["finite"]
                  else "failed (not finite)")
        md.append(f"| {r['name']} | {r['objective']:.4f} | {margin} | "
                  f"{'yes' if r['feasible'] else 'no'} | {'yes' if r['chosen'] else ''} |")
    return md + [""]


def bound_text(problem: Problem, final: dict, names, bound: dict, source: str,
               who: str = "this design") -> list[str]:
    """The section that sets the design beside the non-causal bound of its problem
    (`ambujax.analysis.bound`; `bound` is the ``bound.json`` that ``studies/bound.py`` writes,
    `source` its name): per scenario the a_w cut of both. A bound computed for another problem
    (another scenario set, limit, margin, hardware bounds) or objective is not compared: the
    section says what differs. `who` names the design in the table."""
    from ..analysis import bound as B

    out = ["## Against the non-causal bound", ""]
    weights = dict(problem.objective)
    entry = next((r for r in bound.get("results", {}).values()
                  if r.get("objective_weights") == weights), None)
    if entry is None:
        return out + [f"{source} holds no bound for this objective ({weights}); run "
                      "`python studies/bound.py` for it.", ""]
    diff = B.differences(entry.get("signature", {}), problem)
    if diff:
        return out + [f"The bound in {source} was computed for another problem (it differs in "
                      f"{', '.join(diff)}); run `python studies/bound.py` for this one.", ""]
    b = entry["bound"]
    out += [f"The best force schedule found with the whole ride known in advance (the road, "
            f"the speed and the load; {source}), under the same limits and "
            f"{100 * float(problem.margin):g} % margin, with the air spring's volume and "
            "damping free. Every controller's ride is one such schedule, so no controller of "
            "this hardware does better on these rides than the best schedule; the one found "
            f"(by the same optimizer, {b.get('iterations', '?')} iterations, stopped by "
            f"{'its convergence test' if b.get('stop') == 'converged' else 'its iteration limit'}"
            ") is a lower estimate of that best. "
            "The gap is what a controller loses by not knowing the road ahead: the rear axle "
            "meets each road feature one wheelbase after the front.", "",
            f"Objective: {who} {final['objective']:.4f}, bound {b['objective']:.4f}.", "",
            f"| scenario | a_w cut, {who} | a_w cut, bound | limit that binds the bound |",
            "|---|---:|---:|---|"]
    per = final["per_scenario"]["reduction_a_w_pct"]
    for i, sc in enumerate(names):
        s = b["scenarios"].get(sc)
        out.append(f"| {sc} | {float(per[i]):.1f} % | "
                   + (f"{s['reduction_a_w_pct']:.1f} % | {s['binding']} |" if s else "— | — |"))
    return out + [""]


def write_results(problem: Problem, result, out, names, before: dict | None = None,
                  robustness: list | None = None, bound: tuple | None = None):
    """Write the optimized design (TOML, JSON), the convergence plot and the before/after
    tables (Markdown) into `out`; with `robustness` (the rows of
    `ambujax.analysis.robustness.robustness_check` on the optimized design), its section and
    its summary too; with `bound` (``(bound.json's content, its name)``, `bound_text`), the
    comparison with the non-causal bound. Returns the summary dict."""
    from .. import io

    out = Path(out)
    before = final_check(problem, problem.space.initial()) if before is None else before
    described = problem.space.describe(result.state.z)
    io.atomic_write_text(out / "design.toml", design_toml(
        described, "ambujax optimized design (values inside their bounds; SI units)",
        problem.space.controller_name))
    summary = {
        "controller": problem.space.controller_name,
        "objective_weights": dict(problem.objective),
        "design": described,
        "objective": result.final["objective"],
        "objective_paper_design": before["objective"],
        "all_constraints_satisfied": result.final["all_satisfied"],
        "margin_required": result.final.get("margin_required", 0.0),
        "margin_met": result.final.get("margin_met", result.final["all_satisfied"]),
        "iterations": int(result.state.iteration),
        "stop": result.final.get("stop", "max_iter"),
        "rejected_steps": int(result.state.rejected),
        "wall_time_s": result.wall_time_s,
        "compile_time_s": result.compile_time_s,
        "scenarios": {
            name: {k: float(result.final["per_scenario"][k][i]) for k in
                   ("a_w", "vdv", "a_w_head", "max_force", "max_force_cmd", "max_stroke",
                    "max_speed", "rms_force", "reduction_a_w_pct")}
            | {"margins": {c: float(result.final["margins"][i, j])
                           for j, c in enumerate(CONSTRAINT_NAMES)}}
            for i, name in enumerate(names)},
    }
    if "starts" in result.final:
        summary["starts"] = result.final["starts"]
    if robustness is not None:
        summary["robustness"] = {**R.summary(robustness), "cases": robustness}
    io.write_json(out / "design.json", summary)
    convergence_figure(result.history, out / "convergence.png",
                       margin=float(problem.margin))
    md = ["# Optimized design", "",
          f"{summary['iterations']} iterations"
          f"{' (stopped by the convergence test)' if summary['stop'] == 'converged' else ''} "
          f"({summary['rejected_steps']} trial steps rejected), wall time {result.wall_time_s:.1f} s (compile {result.compile_time_s:.1f} "
          f"s). Objective {before['objective']:.4f} (paper design) → "
          f"{result.final['objective']:.4f}. All true constraints satisfied: "
          f"{'yes' if result.final['all_satisfied'] else 'no'}"
          + (f"; with the required {100 * summary['margin_required']:g} % margin: "
             f"{'yes' if summary['margin_met'] else 'no'}" if summary['margin_required'] else "")
          + ".", "",
          "![Objective and worst margin per iteration](convergence.png)", "",
          *_starts_text(result.final.get("starts")),
          "## Before and after", "", scenario_table(problem, before, result.final, names), "",
          "## Constraint margins of the optimized design (re-simulated)", "",
          margins_table(problem, result.final, names), "",
          *(["## Robustness check of the optimized design", "",
              R.report_text(robustness), ""] if robustness is not None else []),
          *(bound_text(problem, result.final, names, *bound) if bound is not None else []),
          "## Design variables", "", "| variable | paper | optimized | bounds | unit |",
          "|---|---|---|---|---|"]
    init = problem.space.describe(problem.space.initial())
    for name, d in described.items():
        md.append(f"| {name} | {np.round(np.asarray(init[name]['value']), 4).tolist()} | "
                  f"{np.round(np.asarray(d['value']), 4).tolist()} | "
                  f"[{np.round(np.min(d['lower']), 4)}, {np.round(np.max(d['upper']), 4)}] | "
                  f"{d['unit']} |")
    md.append("")
    io.atomic_write_text(out / "optimized_design.md", "\n".join(md))
    return summary
