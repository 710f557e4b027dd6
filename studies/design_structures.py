"""Study: which controller structure gives the best design inside the motors' limits?

Seven structures, each tuned together with the air spring's volume and damping by the design
optimizer on the same problem — the default scenario set (step and Watt hump at 20 km/h, ISO
8608 class C at 60 km/h, nominal and Table 5 load), 8 s rides, the a_w objective, every true
limit kept at least `MARGIN` inside its rating:

- ``passive``: the air spring and damper alone;
- ``skyhook``: absolute-velocity damping, one gain;
- ``lqr``: LQR on the nominal model, its three weight scales;
- ``mrac``: the model-reference adaptive controller (reference model, feedforward, Γ rates);
- ``sof``: static output feedback, 64 gains from the 16 mount readings to the four motors;
- ``sof_mrac``: that feedback as the baseline, the MRAC as an augmentation around it
  (Lavretsky-Wise);
- ``sof_mrac_preview``: that controller with the wheelbase preview's feedforward
  (`ambujax.controllers.preview`: the road under the front wheels, estimated from the front
  axle's sensors, delayed by wheelbase / speed for the rear).

Beside them, from the adaptation study's record (``studies/designs/adaptation/``, when it is
there): the adaptive and the fixed design over the uncertainty set and the oracle bound, their
worst a_w on its fresh sample.

Writes ``OUT/structures/``: one resumable optimizer run folder per structure (interrupt the
study and run it again: each run continues from its last checkpoint, a finished one and a
finished stroke front are read back), ``structures.md`` / ``structures.json`` (a_w, VDV, head
a_w and the a_w cut per scenario, every limit's margin, and for the adaptive structures the
same design with adaptation off, Γ = 0: its a_w cut and worst margin), and the comfort-against-stroke front of the best two structures
(``stroke_front.png``), each point re-optimized from that structure's design with the stroke
limit changed.

Run: ``python studies/design_structures.py [--out DIR] [--quick]`` (``--quick``: 2 s rides and
a few iterations, to try the study in about ten minutes; its numbers are not results).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ambujax import design as D
from ambujax import io
from ambujax.report import fmt
from ambujax import use_float64
from ambujax.analysis import optimize as O
from ambujax.analysis import pareto
from ambujax.report import optimize as report_optimize

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)

HERE = Path(__file__).resolve().parent
BOUND = HERE / "designs" / "bound.json"
"""The non-causal bound of the same problem (``python studies/bound.py``), set beside the best
structure."""
MARGIN = 0.01
"""Margin every true limit keeps (a fraction of the limit), as the design-quality targets ask."""
STRUCTURES = {
    # name: (the [optimize] settings that differ from the common ones, label)
    "passive": ({"learning_rate": 0.05, "max_iter": 200}, "passive air spring and damper"),
    "skyhook": ({"learning_rate": 0.05, "max_iter": 200}, "skyhook"),
    "lqr": ({"learning_rate": 0.05, "max_iter": 200}, "LQR weights"),
    "mrac": ({"learning_rate": 0.1, "max_iter": 300}, "MRAC"),
    "sof": ({"learning_rate": 0.002, "warmup": 20, "max_iter": 300,
             "start": "designs/sof.toml"}, "static output feedback"),
    "sof_mrac": ({"learning_rate": 0.0005, "warmup": 10, "max_iter": 300,
                  "start": "designs/sof_mrac.toml"}, "output feedback + MRAC augmentation"),
    "sof_mrac_preview": ({"learning_rate": 0.0005, "warmup": 10, "max_iter": 300,
                          "step_scale": {"sof_mrac_preview.preview_gain": 8.0},
                          "start": "designs/sof_mrac_preview.toml"},
                         "output feedback + MRAC + wheelbase preview"),
}
"""The structures, in the order they run. The three with 64 gains start from their designs in
``studies/designs/`` (written by ``studies/design_sof.toml``, ``studies/design_sof_mrac.toml``
and ``studies/preview.toml``, the same problem: 800, 1391 and 1200 iterations, too long to
repeat here) and are refined under this study's settings; the others start from the paper's
design.
Each structure's start is screened against the paper's design, the better one kept."""
COMMON = {"objective": "a_w", "margin": MARGIN, "duration": 8.0, "dt": 1e-3, "method": "adam",
          "lr_decay": 0.997, "inner": 10, "penalty0": 10.0, "max_penalty": 100.0,
          "patience": 200, "rel_tol": 1e-3, "checkpoint_every": 10}
"""The [optimize] settings every structure shares."""
ADAPTIVE = ("mrac", "sof_mrac", "sof_mrac_preview")
"""Structures compared with their adaptation switched off (Γ = 0)."""
STROKES = (0.050, 0.0625, 0.075, 0.090)
"""Stroke limits of the front (m)."""
QUICK = {"duration": 2.0, "max_iter": 6, "front_iter": 3}


def _config(name: str, out: Path, quick: bool) -> dict:
    own, _ = STRUCTURES[name]
    opt = {**COMMON, "controller": name, **own}
    if quick:
        opt.update(duration=QUICK["duration"], max_iter=QUICK["max_iter"])
    if "start" in own:
        opt["start"] = [str(HERE / own["start"])]
    scen = O.load_config(HERE / "design_sof.toml")["scenario"]  # the default scenario set
    return {"optimize": opt, "scenario": scen}


def _gamma_zero(problem, z):
    """The evaluation (per-scenario diagnostics) of design `z` with every adaptation rate 0
    (`ambujax.design.DesignSpace.without_adaptation`)."""
    return D.check_design(problem, *problem.space.without_adaptation(z))["per_scenario"]


def optimize_structure(name: str, out: Path, quick: bool = False):
    """Optimize one structure into ``out/name`` (resumed if that folder holds its run)."""
    cfg = _config(name, out, quick)
    folder = out / name
    t0 = time.perf_counter()

    def progress(rec):
        if rec["iteration"] % 50 == 0:
            state = (f"objective {rec['objective']:.4f}, worst margin "
                     f"{fmt.margin_pct(rec['worst_margin'])} (required {100 * MARGIN:g} %)"
                     if rec["accepted"] else "trial step rejected")
            print(f"  {name} iteration {rec['iteration']}: {state}", flush=True)

    problem, result, run = O.optimize_config(cfg, out=folder,
                                             resume=(folder / "run.json").is_file(),
                                             progress=progress)
    names = run["names"]
    summary = report_optimize.write_results(problem, result, folder, names)
    summary["study_seconds"] = time.perf_counter() - t0
    return problem, result, summary, names


def _row(name, names, per, margins=None):
    if margins is None and "g_true" in per:  # the worst true margin of each scenario
        margins = -np.asarray(per["g_true"])
    return {sc: {"a_w": float(per["a_w"][i]), "vdv": float(per["vdv"][i]),
                 "a_w_head": float(per["a_w_head"][i]),
                 "reduction_a_w_pct": float(per["reduction_a_w_pct"][i]),
                 **({"margins": {c: float(margins[i, j]) for j, c in
                                 enumerate(D.CONSTRAINT_NAMES)}} if margins is not None else {})}
            for i, sc in enumerate(names)}


def _table(results: dict, names: list, random: set) -> list:
    """The per-scenario table; a limit that applies on random roads only shows — elsewhere."""
    md = ["| structure | scenario | a_w (m/s²) | a_w cut | VDV (m/s^1.75) | head a_w (m/s²) | "
          + " | ".join(f"{c} margin" for c in D.CONSTRAINT_NAMES)
          + " | a_w cut, Γ = 0 | worst margin, Γ = 0 |",
          "|---|---|---:|---:|---:|---:|" + "---:|" * len(D.CONSTRAINT_NAMES) + "---:|---:|"]
    for name, r in results.items():
        for sc in names:
            s = r["scenarios"][sc]
            g0 = r.get("gamma_zero", {}).get(sc)
            margins = " | ".join(
                "—" if D.constraint(c).random_only and sc not in random
                else f"{100 * s['margins'][c]:+.1f} %" for c in D.CONSTRAINT_NAMES)
            md.append(f"| {name} | {sc} | {s['a_w']:.4f} | {s['reduction_a_w_pct']:.1f} % | "
                      f"{s['vdv']:.3f} | {s['a_w_head']:.4f} | {margins} | "
                      + (f"{g0['reduction_a_w_pct']:.1f} % | "
                         f"{100 * _worst(g0['margins'], sc in random):+.1f} %" if g0
                         else "— | —") + " |")
    return md


def _worst(margins: dict, random: bool) -> float:
    """The smallest margin among the limits that apply (the r.m.s. force on random roads)."""
    return min(m for c, m in margins.items() if random or not D.constraint(c).random_only)


def _front_figure(fronts: dict, path: Path):
    import matplotlib.pyplot as plt

    from ambujax.report.plots import save_figure

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for k, (name, pts) in enumerate(fronts.items()):
        x = [1e3 * p["limit"] for p in pts]
        color = f"C{k}"
        ax.plot(x, [p["worst_reduction_pct"] for p in pts], "o-", color=color,
                label=f"{name}: worst scenario")
        ax.plot(x, [p["mean_reduction_pct"] for p in pts], "s--", color=color, alpha=0.6,
                label=f"{name}: mean")
        for p, xi in zip(pts, x):
            if not p["feasible"]:
                ax.plot(xi, p["worst_reduction_pct"], "kx", ms=10)
    ax.set_xlabel("stroke limit (mm)")
    ax.set_ylabel("a_w cut against the non-isolated ambulance (%)")
    ax.set_title("Comfort against stroke, best two structures (x: no feasible design)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)


ADAPTATION = HERE / "designs" / "adaptation"
"""The adaptation study's kept record (``python studies/adaptation.py [--oracle]``)."""


def _uncertainty_rows() -> list:
    """The adaptive and fixed designs over the uncertainty set and the oracle bound, from the
    adaptation study's record (nothing when it is not there)."""
    path = ADAPTATION / "adaptation.json"
    if not path.is_file():
        return []
    a = json.loads(path.read_text())
    oracle = ADAPTATION / "oracle.json"
    o = json.loads(oracle.read_text()) if oracle.is_file() else None
    md = ["## Over the uncertainty set", "",
          f"From `{path.relative_to(HERE.parent)}`: optimized over `{a['problem']}` "
          f"({a['cases']} sampled rides beside the nominal ones; worst ride's a_w ratio), "
          f"judged on a fresh sample (seed {a['fresh_seed']}).", "",
          "| design | worst a_w (m/s²) | every limit with its margin |", "|---|---:|---|"]
    for key, label in (("adaptive", "adaptive (sof_mrac)"), ("fixed", "fixed (Γ = 0, sof)")):
        md.append(f"| {label} | {a[key + '_worst_a_w']:.4f} | "
                  f"{'yes' if a['limits_ok'][key] else 'no'} |")
    if o is not None:
        md.append(f"| oracle bound: each hump ride's own best fixed design | "
                  f"{o['oracle_worst_a_w']:.4f} | yes |")
    return md + [""]


def run(out: Path, quick: bool = False) -> dict:
    t0 = time.perf_counter()
    folder = Path(out) / "structures"
    results, problems = {}, {}
    for name in STRUCTURES:
        print(f"== {name}", flush=True)
        problem, result, summary, names = optimize_structure(name, folder, quick)
        r = {"label": STRUCTURES[name][1], "objective": summary["objective"],
             "margin_met": summary["margin_met"], "iterations": summary["iterations"],
             "stop": summary["stop"], "wall_time_s": summary["wall_time_s"],
             "scenarios": _row(name, names, result.final["per_scenario"],
                               result.final["margins"])}
        if name in ADAPTIVE:
            r["gamma_zero"] = _row(name, names, _gamma_zero(problem, result.state.z))
        results[name] = r
        problems[name] = (problem, result.state.z)
    ranked = sorted(results, key=lambda n: (not results[n]["margin_met"],
                                            results[n]["objective"]))
    best_two = ranked[:2]
    fronts = {}
    for name in best_two:
        saved = folder / name / "stroke_front.json"  # a finished front is read back
        if saved.is_file():
            fronts[name] = json.loads(saved.read_text())
            continue
        print(f"== stroke front: {name}", flush=True)
        problem, z = problems[name]
        settings = O.settings_from_config(_config(name, folder, quick))
        n = QUICK["front_iter"] if quick else 100
        fronts[name] = pareto.limit_front(problem, "stroke", STROKES, max_iter=n,
                                          settings=settings, start=z)
        io.write_json(saved, fronts[name])
    _front_figure(fronts, folder / "stroke_front.png")
    wall = time.perf_counter() - t0
    io.write_json(folder / "structures.json", {"structures": results, "ranked": ranked,
                                               "stroke_front": fronts, "quick": quick,
                                               "wall_time_s": wall})
    md = ["# Controller structures on the same design problem", "",
          f"Each structure is tuned with the air spring's volume and damping on the default "
          f"scenario set ({'2' if quick else '8'} s rides), objective a_w, every true limit at "
          f"least {100 * MARGIN:g} % inside its rating. The a_w cut is against the "
          "non-isolated ambulance on the same ride; margin = 1 - value / limit.", ""]
    if quick:
        md += ["**Quick run (`--quick`): a few iterations on 2 s rides; these numbers are not "
               "results.**", ""]
    md += ["| structure | objective (a_w ratio) | every limit with its margin | iterations | "
           "stop | wall time (s) |", "|---|---:|---|---:|---|---:|"]
    for name in ranked:
        r = results[name]
        md.append(f"| {name} ({r['label']}) | {r['objective']:.4f} | "
                  f"{'yes' if r['margin_met'] else 'no'} | {r['iterations']} | {r['stop']} | "
                  f"{r['wall_time_s']:.0f} |")
    random = {D.Scenario(**s).name for s in _config("passive", folder, quick)["scenario"]
              if D.Scenario(**s).random}
    md += ["", "## Per scenario", "", *_table(results, names, random), "",
           "## Comfort against stroke, best two structures", "",
           "Each point re-optimizes the structure from its design above with the stroke limit "
           "changed (every other limit at its rating).", "",
           "| structure | stroke limit (mm) | worst a_w cut | mean a_w cut | limits held |",
           "|---|---:|---:|---:|---|"]
    for name, pts in fronts.items():
        for p in pts:
            md.append(f"| {name} | {1e3 * p['limit']:.1f} | {p['worst_reduction_pct']:.1f} % | "
                      f"{p['mean_reduction_pct']:.1f} % | {'yes' if p['feasible'] else 'no'} |")
    md += ["", "![stroke front](structures/stroke_front.png)", ""]
    if BOUND.is_file():  # the best structure beside the non-causal bound of the same problem
        best = results[ranked[0]]
        final = {"objective": best["objective"], "per_scenario": {"reduction_a_w_pct": [
            best["scenarios"][sc]["reduction_a_w_pct"] for sc in names]}}
        md += report_optimize.bound_text(problems[ranked[0]][0], final, names,
                                         json.loads(BOUND.read_text()),
                                         str(BOUND.relative_to(HERE.parent)),
                                         who=f"the best structure ({ranked[0]})")
    md += _uncertainty_rows()
    md += [f"_Study wall time {wall:.0f} s._", ""]
    io.atomic_write_text(folder / "structures.md", "\n".join(md))
    io.atomic_write_text(Path(out) / "design_structures.md", "\n".join(md))
    return results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--quick", action="store_true",
                    help="2 s rides and a few iterations (tries the study; not results)")
    args = ap.parse_args(argv)
    run(args.out, args.quick)
    print((args.out / "design_structures.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
