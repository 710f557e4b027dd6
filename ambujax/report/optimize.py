"""The optimizer's results: the design files, the convergence figure and the Markdown tables."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..analysis import robustness as R
from ..design import CONSTRAINT_NAMES, Problem, design_toml
from ..simulation import status_word
from . import fmt


def scenario_table(problem: Problem, before: dict, after: dict, names) -> str:
    """Markdown table: the initial design against the optimized one, per scenario."""
    lines = ["| scenario | design | a_w (m/s²) | a_w cut | VDV (m/s^1.75) "
             "| peak force command (N) | max stroke (mm) | max motor speed (m/s) | r.m.s. force command (N) | limits |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for i, name in enumerate(names):
        for label, res in (("initial", before), ("optimized", after)):
            ps = res["per_scenario"]
            ok = bool(np.all(res["constraints_true"][i] <= 0) and ps["status"][i] == 0)
            verdict = ("held" if ok else "⚠ broken" if ps["status"][i] == 0
                       else f"FAILED RIDE ({status_word(ps['status'][i])})")
            lines.append(
                f"| {name} | {label} | {fmt.number(ps['a_w'][i])} | "
                f"{ps['reduction_a_w_pct'][i]:.1f} % | {fmt.number(ps['vdv'][i])} | "
                f"{fmt.number(ps['max_force_cmd'][i])} | {fmt.shown(ps['max_stroke'][i], 'm')[0]} "
                f"| {fmt.number(ps['max_speed'][i])} | {fmt.number(ps['rms_force'][i])} | "
                f"{verdict} |")
    return "\n".join(lines)


def margins_table(problem: Problem, result: dict, names) -> str:
    """Markdown table of every limit's margin ``1 − value / limit`` (%) per scenario, and the
    smooth maximum's gap to the true maximum (% of the limit)."""
    lines = [f"| scenario | peak force {fmt.MARGIN} | stroke margin | motor speed margin | "
             "r.m.s. force margin | smooth-max gap (force, stroke, speed) |",
             "|---|---:|---:|---:|---:|---|"]
    m = result["margins"]
    gap = result["smooth_gap"]
    for i, name in enumerate(names):
        rms = "— (random roads only)" if not bool(problem.batch.random[i]) \
            else fmt.margin_pct(m[i, 3])
        lines.append(f"| {name} | {fmt.margin_pct(m[i, 0])} | {fmt.margin_pct(m[i, 1])} | "
                     f"{fmt.margin_pct(m[i, 2])} | {rms} | "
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
    ax[0].plot(its, [r["objective"] for r in hist], color="C0", lw=1, label="iterate")
    bad = [r for r in hist if not r.get("feasible")]
    if bad:
        ax[0].plot([r["iteration"] for r in bad], [r["objective"] for r in bad], "x",
                   color="C3", ms=4, label=f"iterate short of the {100 * margin:g} % margin")
    ok = [r for r in hist if r.get("feasible")]
    if ok:
        best = min(ok, key=lambda r: r["objective"])
        ax[0].plot(best["iteration"], best["objective"], "o", color="C2",
                   label=f"answer: best iterate with every margin ≥ {100 * margin:g} %")
    ax[0].legend(fontsize=8)
    ax[0].set_ylabel("objective (ratio to non-isolated, -)")
    ax[0].set_title("Design optimization: objective and worst limit margin")
    ax[1].plot(its, [100 * r["worst_margin"] for r in hist], label="worst margin")
    ax[1].axhline(0.0, color="k", lw=0.8, label="limit (margin 0)")
    if margin:
        ax[1].axhline(100 * margin, color="C2", ls="--", lw=0.8, label="required margin")
    ax[1].set_ylabel(f"worst {fmt.MARGIN} (%)")
    ax[1].set_xlabel("iteration (-)")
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
          f"| start | objective | worst {fmt.MARGIN} | every limit held | chosen |",
          "|---|---:|---:|---|---|"]
    for r in rows:
        margin = (fmt.margin_pct(r["worst_margin"]) if r["finite"]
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
                  robustness: list | None = None, bound: tuple | None = None,
                  compare: dict | None = None, histories: bool = True):
    """Write the optimized design (TOML, JSON), the convergence plot and the report
    (``optimized_design.md``) into `out`, and return the summary dict.

    The report says in words and numbers how the optimized design and the initial one meet
    every limit (`ambujax.report.compare`), gives per scenario the comfort of the non-isolated
    ambulance, of the designs in `compare` (``label -> (params, controller)``, e.g. the paper's
    design), of the initial design and of the optimized one, every margin, and — for an
    adaptive controller — the optimized design with its adaptation off (Γ = 0,
    `DesignSpace.without_adaptation`). With `histories`, ``time_histories.png`` shows the
    nominal-load rides (acceleration, stroke, motor force, limits drawn) of the non-isolated
    ambulance, the `compare` designs (or else the initial design) and the optimized one. With
    `robustness` (the rows of `ambujax.analysis.robustness.robustness_check`), its section and
    summary; with `bound` (``(bound.json's content, its name)``, `bound_text`), the comparison
    with the non-causal bound."""
    from .. import io
    from ..controllers import Passive
    from ..design import check_design
    from . import compare as CMP

    out = Path(out)
    space = problem.space
    z0, z = space.initial(), result.state.z
    described = space.describe(z)
    io.atomic_write_text(out / "design.toml", design_toml(
        described, "ambujax optimized design (values inside their bounds; SI units)",
        space.controller_name))
    designs = {label: pc for label, pc in (compare or {}).items()}
    designs["initial design"] = (space.params(z0), space.controller(z0))
    designs["optimized"] = (space.params(z), space.controller(z))
    adaptive = True
    try:
        designs["optimized, Γ = 0"] = space.without_adaptation(z)
    except ValueError:  # a controller that does not adapt
        adaptive = False
    checks = {label: check_design(problem, *pc) for label, pc in designs.items()}
    before = checks["initial design"] if before is None else before
    required = float(problem.margin)
    limits = {label: CMP.worst_limits(problem, checks[label], pc[0], names)
              for label, pc in designs.items()}
    summary = {
        "controller": space.controller_name,
        "objective_weights": dict(problem.objective),
        "design": described,
        "objective": result.final["objective"],
        "objective_initial_design": before["objective"],
        "all_constraints_satisfied": result.final["all_satisfied"],
        "margin_required": result.final.get("margin_required", 0.0),
        "margin_met": result.final.get("margin_met", result.final["all_satisfied"]),
        "iterations": int(result.state.iteration),
        "stop": result.final.get("stop", "max_iter"),
        "rejected_steps": int(result.state.rejected),
        "wall_time_s": result.wall_time_s,
        "compile_time_s": result.compile_time_s,
        "units": {"a_w": "m/s^2", "vdv": "m/s^1.75", "a_w_head": "m/s^2", "max_force": "N",
                  "max_force_cmd": "N", "max_stroke": "m", "max_speed": "m/s",
                  "rms_force": "N", "reduction_a_w_pct": "%",
                  "margins": "fraction of the limit: 1 - value/limit"},
        "scenarios": {
            name: {k: float(result.final["per_scenario"][k][i]) for k in
                   ("a_w", "vdv", "a_w_head", "max_force", "max_force_cmd", "max_stroke",
                    "max_speed", "rms_force", "reduction_a_w_pct")}
            | {"margins": {c: float(result.final["margins"][i, j])
                           for j, c in enumerate(CONSTRAINT_NAMES)}}
            for i, name in enumerate(names)},
        "compared": {label: {"objective": checks[label]["objective"],
                             "limits": limits[label],
                             "a_w": [float(x) for x in checks[label]["per_scenario"]["a_w"]],
                             "reduction_a_w_pct": [float(x) for x in
                                                   checks[label]["per_scenario"][
                                                       "reduction_a_w_pct"]]}
                     for label in designs},
        "non_isolated_a_w": [float(x) for x in np.asarray(problem.reference["a_w"])],
        "scenario_names": list(names),
    }
    if "starts" in result.final:
        summary["starts"] = result.final["starts"]
    if robustness is not None:
        summary["robustness"] = {**R.summary(robustness), "cases": robustness}
    io.write_json(out / "design.json", summary)
    convergence_figure(result.history, out / "convergence.png", margin=required)
    if histories:
        shown = [lb for lb in designs if lb in (compare or {})] or ["initial design"]
        trajs = {"non-isolated": CMP.rides(problem, space.params(z0), Passive(), "nonisolated")}
        trajs |= {lb: checks[lb]["trajectories"] for lb in [*shown, "optimized"]}
        CMP.time_history_figure(problem, trajs, names, out / "time_histories.png")
    stop = ("stopped by its convergence test" if summary["stop"] == "converged"
            else "stopped at its iteration limit")
    words = [CMP.limits_words(f"The {lb}" if lb != "optimized" else "The optimized design",
                              limits[lb], required)
             for lb in ["optimized", *[x for x in designs if x not in ("optimized",
                                                                     "optimized, Γ = 0")]]]
    md = ["# Optimized design", "",
          f"**Result.** The objective — the patient's comfort as a ratio to the non-isolated "
          f"ambulance on the same rides ({_objective_words(problem)}), lower is better — is "
          f"**{result.final['objective']:.4g}** for the optimized design, against "
          f"{before['objective']:.4g} for the initial design"
          + "".join(f", {checks[lb]['objective']:.4g} for the {lb}" for lb in (compare or {}))
          + f". {' '.join(words)}"
          + "".join(" " + CMP.lower_but_broken(f"The {lb}", limits[lb], checks[lb]["objective"],
                                               result.final["objective"])
                    for lb in designs if lb not in ("optimized", "optimized, Γ = 0")), "",
          f"{summary['iterations']} iterations ({stop}; {summary['rejected_steps']} trial steps "
          f"rejected), wall time {result.wall_time_s:.1f} s (compilation "
          f"{result.compile_time_s:.1f} s); every limit had to keep a margin of "
          f"{100 * required:g} %.", "",
          "![Objective and worst margin per iteration: the answer is the best iterate that "
          "keeps every margin](convergence.png)", "",
          *_starts_text(result.final.get("starts")),
          "## Every limit, closest ride", "",
          "For each design, the ride on which it comes closest to each limit (or goes "
          f"furthest beyond it); {fmt.MARGIN} in %, negative beyond the limit. The r.m.s. force "
          "counts on random roads only.", "",
          CMP.limits_table({lb: limits[lb] for lb in designs}, required), "",
          "## Comfort per ride", "",
          CMP.comfort_table(problem, checks, names), ""]
    if histories:
        md += [f"![Nominal-load rides: the pelvis's Wk-weighted acceleration, the stroke of the "
               f"AVI unit that moves most and the motor force command that is largest, limits "
               f"dashed; {', '.join(trajs)}](time_histories.png)", ""]
    if adaptive:
        g0 = checks["optimized, Γ = 0"]
        md += ["## The adaptation's share (Γ = 0)", "",
               "The optimized design ridden again with every adaptation rate 0 (the same "
               "vehicle and fixed controller, nothing learnt): objective "
               f"{g0['objective']:.4g} against {result.final['objective']:.4g} adapting "
               f"({100 * (g0['objective'] / result.final['objective'] - 1):+.1f} %). "
               + CMP.limits_words("With Γ = 0 the design", limits["optimized, Γ = 0"],
                                  required), ""]
    md += ["## Before and after", "", scenario_table(problem, before, result.final, names), "",
           "## Margins of the optimized design, every ride (re-simulated)", "",
           margins_table(problem, result.final, names), "",
           *(["## Robustness check of the optimized design", "",
              R.report_text(robustness), ""] if robustness is not None else []),
           *(bound_text(problem, result.final, names, *bound) if bound is not None else []),
           "## Design variables", "", "| variable | initial | optimized | bounds | unit |",
           "|---|---|---|---|---|"]
    init = space.describe(z0)
    for name, d in described.items():
        md.append(f"| {name} | {_values(init[name]['value'])} | {_values(d['value'])} | "
                  f"[{fmt.number(np.min(d['lower']))}, {fmt.number(np.max(d['upper']))}] | "
                  f"{d['unit']} |")
    md.append("")
    io.atomic_write_text(out / "optimized_design.md", "\n".join(md))
    return summary


def _values(value) -> str:
    """A design variable's value for a table cell: 4 significant figures; an array as its
    shape and range (its entries are in ``design.toml``)."""
    a = np.asarray(value, float)
    if a.size == 1:
        return fmt.number(a.item())
    if a.size <= 4:
        return "[" + ", ".join(fmt.number(x) for x in a.ravel()) + "]"
    return (f"{' × '.join(str(n) for n in a.shape)} values in "
            f"[{fmt.number(a.min())}, {fmt.number(a.max())}]")


def _objective_words(problem: Problem) -> str:
    """The objective in words: which metrics, how the rides are combined."""
    w = dict(problem.objective)
    metrics = " and ".join({"a_w": "the pelvis's a_w", "vdv": "VDV",
                            "a_w_head": "the head's a_w"}[k] for k in w)
    if len(w) > 1:
        metrics = "the weighted mean of " + metrics
    u = problem.uncertainty
    how = ("on the worst ride" if u is not None and u.statistic == "worst" else
           "at a quantile of the rides" if u is not None and u.statistic == "quantile"
           else "averaged over the rides")
    return f"{metrics}, {how}"
