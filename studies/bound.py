"""Study: how much comfort do the motors' limits allow at all? The non-causal bound.

The default design problem (``studies/design.toml``: the default scenario set, 8 s rides, every
true limit kept 1 % inside its rating) solved for a force schedule instead of a controller
(`ambujax.analysis.bound`): per scenario, the four motor forces at every sample, chosen knowing
the whole ride, with the air spring's volume and damping free. Every controller's ride is one
such schedule, so no causal design of the same hardware can beat it on these scenarios and
limits. It starts from the replay of the best causal design known (``studies/designs/
sof_mrac.toml``, the start of the default problem), so it is at least that good by construction,
and is optimized by the design optimizer itself for two objectives: the default problem's a_w
ratio and the composite comfort (a_w, VDV and head a_w ratios).

Writes ``OUT/bound/``: one resumable optimizer run folder per objective (``a_w/``,
``comfort/``; interrupt and run again to continue; ``--overwrite`` moves them aside and starts
again), ``bound.json`` and ``bound.md`` (per
scenario: the causal design and the bound, a_w, VDV, head a_w, a_w cut, every margin and the
limit that binds), ``schedule_<objective>.npz`` (the bound's forces, N) and
``bound_watt.png`` (the Watt hump ride, nominal load: pelvis acceleration, stroke and motor
force of the causal design against the bound, limits drawn).

Run: ``python studies/bound.py [--out DIR] [--quick]`` (about 11 min on the 2-core machine;
``--quick``: 2 s rides and a few iterations, to try it; its numbers are not results).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from io import BytesIO
from pathlib import Path

import equinox as eqx
import numpy as np

from ambujax import design as D
from ambujax import io
from ambujax.report import fmt
from ambujax import use_float64
from ambujax.analysis import bound as B
from ambujax.analysis import optimize as O

use_float64()

HERE = Path(__file__).resolve().parent
PROBLEM = HERE / "design.toml"
"""The design problem bounded: its scenarios, limits, margin and hardware variables."""
CAUSAL = HERE / "designs" / "sof_mrac.toml"
"""The causal design compared with the bound, and the bound's start (replayed)."""
OBJECTIVES = ("a_w", "comfort")
KNOT = 5
"""Samples between the schedule's knots (5 ms at 1 kHz: forces up to about 100 Hz)."""
SETTINGS = {"lr_decay": 0.997, "warmup": 0, "inner": 10, "penalty0": 10.0, "max_penalty": 100.0,
            "patience": 100, "rel_tol": 1e-3}
"""Optimizer settings of the bound, both objectives."""
LEARNING_RATE = {"a_w": 0.01, "comfort": 0.003}
"""Adam's step per objective (the schedule's unit is the peak force: a step of 0.01 moves a force
by about 1 % of it). Measured on this problem (2026-12-18): a_w 0.0100 after 1000 iterations at
0.01, 0.0106 at 0.003; the composite 0.0255 after 600 at 0.003, and at 0.01 its best (0.0393)
came within 70 iterations, after which the multipliers pushed the iterate 2-3 % inside the
limits and the convergence test stopped it."""
MAX_ITER = 1000
QUICK = {"duration": 2.0, "max_iter": 8}
PREVIEW_PROBLEM = HERE / "preview.toml"
"""The preview design problem (the default one with the wheelbase preview switched on)."""
PREVIEW_CAUSAL = HERE / "designs" / "sof_mrac_preview.toml"
"""Its design (``ambujax optimize --config studies/preview.toml``): the causal design set beside
the preview-limited bounds, and their start (replayed, masked)."""
PREVIEW_ROADS = ("watt",)
"""The preview-limited bounds are of these scenarios alone (the issue's target is the hump's a_w
cut, nominal and Table 5 load): the most any controller with that look-ahead could give there,
whatever it gave on the other rides."""
DISTANCES = (0.0, 1.0, 2.0, 3.0, 5.0)
"""Look-ahead ahead of the front axle (m). 0: the road known where the front wheels meet it
(the wheelbase preview's information, and every causal controller's)."""
PREVIEW_LEAD = 6.0
"""Run-up (m) of the preview-limited bounds' rides: the hump begins 6 m into the ride (1 m in
the design problem) so that every look-ahead of `DISTANCES` is a real limit (a look-ahead as
long as the run-up knows the whole ride: the non-causal bound)."""


def _config(objective: str, quick: bool, problem_file: Path = PROBLEM, roads=None,
            lead: float | None = None) -> dict:
    """The bounded problem's config: `problem_file` with `objective`, its scenarios on `roads`
    only (None: all), with the run-up `lead` (m; None: the file's)."""
    cfg = O.load_config(problem_file)
    opt = {**cfg["optimize"], "objective": objective}
    opt.pop("start", None)  # the bound starts from the causal design's replay, below
    if quick:
        opt["duration"] = QUICK["duration"]
    scenarios = [{**sc, **({} if lead is None else {"lead_m": float(lead)})}
                 for sc in cfg["scenario"] if roads is None or sc["road"] in roads]
    return {**cfg, "optimize": opt, "scenario": scenarios}


def _causal(problem, causal: Path = CAUSAL):
    """``(params, controller)`` of the causal design `causal` in `problem`'s design space."""
    z = D.design_point(causal, problem.space)
    return problem.space.params(z), problem.space.controller(z)


def _rows(per, margins, names) -> dict:
    out = {}
    for i, sc in enumerate(names):
        m = {c: float(margins[i, j]) for j, c in enumerate(D.CONSTRAINT_NAMES)}
        applies = {c: v for c, v in m.items() if not (D.constraint(c).random_only and v >= 1.0)}
        out[sc] = {"a_w": float(per["a_w"][i]), "vdv": float(per["vdv"][i]),
                   "a_w_head": float(per["a_w_head"][i]),
                   "reduction_a_w_pct": float(per["reduction_a_w_pct"][i]),
                   "margins": m, "binding": min(applies, key=applies.get)}
    return out


_EVAL = eqx.filter_jit(lambda problem, p, c: problem.evaluate_design(p, c))


def bound_one(objective: str, folder: Path, quick: bool = False, overwrite: bool = False, *,
              cfg: dict | None = None, causal: Path = CAUSAL,
              preview: float | None = None) -> dict:
    """The bound of the default problem (or of `cfg`'s) for `objective` (run folder `folder`,
    resumed if it holds the run; `overwrite` moves a run there aside and starts again), started
    from the replay of the design `causal`, which is evaluated on the same problem beside it;
    `preview`: the preview-limited bound with that look-ahead (m), None the non-causal one."""
    cfg = _config(objective, quick) if cfg is None else cfg
    problem, settings, run = O.problem_from_config(cfg)
    names = run["names"]
    params, ctrl = _causal(problem, causal)
    bp = B.bound_problem(problem, knot=KNOT, start=(params, ctrl), preview=preview)
    settings = dataclasses.replace(settings, **SETTINGS, step_scale=(),  # one unit: the schedule
                                   learning_rate=LEARNING_RATE[objective])
    t0 = time.perf_counter()

    def progress(rec):
        if rec["iteration"] % 50 == 0 and rec["accepted"]:
            print(f"  {objective} iteration {rec['iteration']}: objective "
                  f"{rec['objective']:.4f}, worst margin {fmt.margin_pct(rec['worst_margin'])}",
                  flush=True)

    result = O.optimize(bp, max_iter=QUICK["max_iter"] if quick else MAX_ITER,
                        settings=settings, out=folder, overwrite=overwrite,
                        resume=(folder / "run.json").is_file() and not overwrite,
                        checkpoint_every=20, progress=progress,
                        config_meta={"config": cfg, "bound": {"knot": KNOT, "preview": preview,
                                                              "start": causal.name}})
    obj_c, _, aux_c = _EVAL(problem, params, ctrl)
    causal_margins = -np.where(np.asarray(aux_c["status"])[:, None] == 0,
                               np.asarray(aux_c["g_true"]), np.nan)
    z = result.state.z
    forces = np.asarray(eqx.filter_jit(lambda b, zz: b.space.feedforward(zz))(bp, z))
    buf = BytesIO()
    np.savez(buf, force=forces, dt=np.asarray(problem.dt), scenarios=np.asarray(names))
    io.atomic_write_bytes(folder.parent / f"schedule_{objective}.npz", buf.getvalue())
    return {
        "objective": objective, "objective_weights": dict(problem.objective),
        "signature": B.signature(problem),
        "bound": {"objective": result.final["objective"],
                  "margin_met": result.final["margin_met"],
                  "iterations": len(result.history), "stop": result.final["stop"],
                  "wall_time_s": result.wall_time_s, "compile_time_s": result.compile_time_s,
                  "vehicle": {k: v["value"] for k, v in bp.space.describe(z).items()},
                  "scenarios": _rows(result.final["per_scenario"], result.final["margins"],
                                     names)},
        "preview_m": preview,
        "causal": {"design": str(causal.relative_to(HERE.parent)), "objective": float(obj_c),
                   "scenarios": _rows({k: np.asarray(v) for k, v in aux_c.items()},
                                      causal_margins, names)},
        "names": names, "problem": bp, "z": z, "params": params, "controller": ctrl,
    }


def _figure(r: dict, path: Path, causal_label: str = "causal design (sof_mrac)",
            bound_label: str | None = None):
    """The Watt hump ride at the nominal load: the causal design against the bound."""
    import matplotlib.pyplot as plt

    from ambujax.model import CORNERS
    from ambujax.report.plots import save_figure

    bp, names = r["problem"], r["names"]
    i = next(k for k, n in enumerate(names) if n.startswith("watt") and "/nominal" in n)
    causal = eqx.filter_jit(lambda pr, p, c: pr.rides(p, c))(bp.problem, r["params"],
                                                            r["controller"])
    ours = eqx.filter_jit(lambda b, zz: b.rides(zz))(bp, r["z"])
    motor = bp.problem.space.base.motor
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    bound_label = bound_label or f"non-causal bound ({r['objective']})"
    for traj, label, style in ((causal, causal_label, "-"), (ours, bound_label, "-")):
        t = np.asarray(traj.t[i])
        ax[0].plot(t, np.asarray(traj.pelvis_wk[i]), style, lw=1, label=label)
        stroke = np.asarray(traj.stroke[i])
        force = np.asarray(traj.force_cmd[i])
        k = int(np.argmax(np.max(np.abs(stroke), axis=0)))
        ax[1].plot(t, 1e3 * stroke[:, k], style, lw=1, label=f"{label}, {CORNERS[k].upper()}")
        j = int(np.argmax(np.max(np.abs(force), axis=0)))
        ax[2].plot(t, 1e-3 * force[:, j], style, lw=1, label=f"{label}, {CORNERS[j].upper()}")
    for a, lim, unit in ((ax[1], 1e3 * float(motor.stroke_limit), "mm"),
                         (ax[2], 1e-3 * float(motor.peak_force), "kN")):
        for sgn in (1, -1):
            a.axhline(sgn * lim, color="k", ls="--", lw=0.8,
                      label=f"limit ±{lim:g} {unit}" if sgn > 0 else None)
    ax[0].set_ylabel("Wk-weighted pelvis\nacceleration (m/s²)")
    ax[1].set_ylabel("AVI stroke at the mount\nof the largest (mm)")
    ax[2].set_ylabel("commanded force of the\nmost loaded motor (kN)")
    ax[2].set_xlabel("time (s)")
    ax[0].set_title("Watt hump at 20 km/h, nominal load: causal design against the bound")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="upper right")
    save_figure(fig, path)


def _table(results: dict) -> list:
    md = ["| objective | scenario | design | a_w (m/s²) | a_w cut | VDV (m/s^1.75) | "
          "head a_w (m/s²) | " + " | ".join(f"{c} margin" for c in D.CONSTRAINT_NAMES)
          + " | binds |", "|---|---|---|---:|---:|---:|---:|"
          + "---:|" * len(D.CONSTRAINT_NAMES) + "---|"]
    for obj, r in results.items():
        for sc in r["names"]:
            for who in ("causal", "bound"):
                s = r[who]["scenarios"][sc]
                margins = " | ".join("—" if D.constraint(c).random_only and s["margins"][c]
                                     >= 1.0 else f"{100 * s['margins'][c]:+.1f} %"
                                     for c in D.CONSTRAINT_NAMES)
                md.append(f"| {obj} | {sc} | {who} | {s['a_w']:.4f} | "
                          f"{s['reduction_a_w_pct']:.1f} % | {s['vdv']:.3f} | "
                          f"{s['a_w_head']:.4f} | {margins} | {s['binding']} |")
    return md


def run(out: Path, quick: bool = False, overwrite: bool = False) -> dict:
    t0 = time.perf_counter()
    folder = Path(out) / "bound"
    results = {}
    for objective in OBJECTIVES:
        print(f"== bound, objective {objective}", flush=True)
        results[objective] = bound_one(objective, folder / objective, quick, overwrite)
    _figure(results["a_w"], folder / "bound_watt.png")
    wall = time.perf_counter() - t0
    keep = ("objective", "objective_weights", "signature", "bound", "causal", "names")
    io.write_json(folder / "bound.json", {
        "problem": str(PROBLEM.relative_to(HERE.parent)), "knot_samples": KNOT,
        "quick": quick, "wall_time_s": wall,
        "results": {k: {f: r[f] for f in keep} for k, r in results.items()}})
    margin = results["a_w"]["problem"].margin
    md = ["# The non-causal bound of the default design problem", "",
          f"The problem of `{PROBLEM.relative_to(HERE.parent)}` (its scenarios, limits and "
          f"{100 * float(margin):g} % margin on every limit) solved for a force schedule that "
          "knows the whole ride, with the air spring's volume and damping free: no controller "
          "of this hardware can do better on these rides. Beside it, the causal design "
          f"`{results['a_w']['causal']['design']}` (the schedule's start, replayed). "
          "Margin = 1 - value / limit; the r.m.s. force limit applies on random roads only.", ""]
    if quick:
        md += ["**Quick run (`--quick`): a few iterations on 2 s rides; these numbers are not "
               "results.**", ""]
    md += ["| objective | causal design | bound | every limit with its margin | iterations | "
           "stop | wall time (s) |", "|---|---:|---:|---|---:|---|---:|"]
    for obj, r in results.items():
        b = r["bound"]
        md.append(f"| {obj} | {r['causal']['objective']:.4f} | {b['objective']:.4f} | "
                  f"{'yes' if b['margin_met'] else 'no'} | {b['iterations']} | {b['stop']} | "
                  f"{b['wall_time_s']:.0f} |")
    md += ["", "## Per scenario", "", *_table(results), "",
           "![Watt hump: causal design against the bound](bound/bound_watt.png)", "",
           f"_Study wall time {wall:.0f} s._", ""]
    io.atomic_write_text(folder / "bound.md", "\n".join(md))
    io.atomic_write_text(Path(out) / "bound.md", "\n".join(md))
    return results


def _preview_figure(rows: list, causal_cut: dict, path: Path):
    """The hump's a_w cut of the preview-limited bound against the look-ahead, both loads, with
    the causal preview design and the 95 % target."""
    import matplotlib.pyplot as plt

    from ambujax.report.plots import save_figure

    fig, ax = plt.subplots(figsize=(7, 4))
    d = [r["preview_m"] for r in rows]
    for (name, cut), marker in zip(causal_cut.items(), ("o", "s")):
        ax.plot(d, [r["cut"][name] for r in rows], marker=marker, lw=1,
                label=f"preview-limited bound, {name}")
        ax.axhline(cut, ls=":", lw=1, color="C2" if marker == "o" else "C3",
                   label=f"causal wheelbase-preview design, {name} ({cut:.1f} %)")
    ax.axhline(95.0, color="k", ls="--", lw=0.8, label="target 95 %")
    low = min([*causal_cut.values(), *(c for r in rows for c in r["cut"].values())])
    ax.set_ylim(low - 1.0, 100.0)
    ax.set_xlabel("look-ahead ahead of the front axle (m)")
    ax.set_ylabel("a_w cut on the Watt hump (%)")
    ax.set_title("Watt hump at 20 km/h: the most a look-ahead could buy, every limit with 1 % "
                 "margin", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    save_figure(fig, path)


def run_preview(out: Path, quick: bool = False, overwrite: bool = False) -> dict:
    """The preview-limited bounds of the preview problem's hump rides (run-up `PREVIEW_LEAD`) at
    every look-ahead of `DISTANCES`, and the causal preview design beside them:
    ``OUT/bound/preview/``."""
    t0 = time.perf_counter()
    folder = Path(out) / "bound" / "preview"
    cfg = _config("a_w", quick, PREVIEW_PROBLEM, PREVIEW_ROADS, PREVIEW_LEAD)
    results = []
    for d in DISTANCES:
        print(f"== preview-limited bound, look-ahead {d:g} m", flush=True)
        results.append(bound_one("a_w", folder / f"lookahead_{d:g}m", quick, overwrite, cfg=cfg,
                                 causal=PREVIEW_CAUSAL, preview=float(d)))
    names = results[0]["names"]
    causal_cut = {n: results[0]["causal"]["scenarios"][n]["reduction_a_w_pct"] for n in names}
    rows = [{"preview_m": r["preview_m"], "objective": r["bound"]["objective"],
             "margin_met": r["bound"]["margin_met"], "iterations": r["bound"]["iterations"],
             "cut": {n: r["bound"]["scenarios"][n]["reduction_a_w_pct"] for n in names},
             "binding": {n: r["bound"]["scenarios"][n]["binding"] for n in names},
             "first_sample": B.information_start(r["problem"].problem,
                                                 r["preview_m"]).tolist()}
            for r in results]
    _preview_figure(rows, causal_cut, folder / "bound_preview.png")
    _figure(results[0], folder / "bound_preview_watt.png",
            causal_label="wheelbase-preview design (sof_mrac_preview)",
            bound_label="preview-limited bound, look-ahead 0 m")
    wall = time.perf_counter() - t0
    keep = ("objective", "objective_weights", "preview_m", "bound", "causal", "names")
    io.write_json(folder / "bound_preview.json", {
        "problem": str(PREVIEW_PROBLEM.relative_to(HERE.parent)), "roads": list(PREVIEW_ROADS),
        "lead_m": PREVIEW_LEAD,
        "knot_samples": KNOT, "quick": quick, "wall_time_s": wall, "curve": rows,
        "causal_cut_pct": causal_cut,
        "results": [{f: r[f] for f in keep} for r in results]})
    dt = results[0]["problem"].problem.dt
    md = ["# The preview-limited bound of the hump", "",
          f"The Watt hump rides of `{PREVIEW_PROBLEM.relative_to(HERE.parent)}` (20 km/h, "
          "nominal and Table 5 load; the same limits, 1 % margin, air spring and damper free; "
          f"the hump {PREVIEW_LEAD:g} m into the ride instead of 1 m) "
          "solved for the force schedule that is zero until the hump can be known — where a "
          "sensor looking the given distance ahead of the front axle first sees it — and free "
          "after, knowing the rest of the hump. No controller with that look-ahead can do "
          "better on these rides (`ambujax.analysis.bound`). Look-ahead 0 m is the information "
          "of the wheelbase preview (the rear road is known from the front axle's passage). "
          "The causal design is the preview problem's, ridden on the same rides.",
          "", "| look-ahead (m) | free from (s) | " + " | ".join(f"a_w cut {n}" for n in names)
          + " | binds | every limit with its margin | iterations |",
          "|---:|---:|" + "---:|" * len(names) + "---|---|---:|"]
    for r in rows:
        md.append(f"| {r['preview_m']:g} | {r['first_sample'][0] * dt:.3f} | "
                  + " | ".join(f"{r['cut'][n]:.1f} %" for n in names)
                  + f" | {', '.join(sorted(set(r['binding'].values())))} | "
                  f"{'yes' if r['margin_met'] else 'no'} | {r['iterations']} |")
    md.append("| causal design | — | " + " | ".join(f"{causal_cut[n]:.1f} %" for n in names)
              + f" | | | `{PREVIEW_CAUSAL.relative_to(HERE.parent)}` |")
    if quick:
        md += ["", "**Quick run (`--quick`): a few iterations on 2 s rides; these numbers are "
               "not results.**"]
    def figures(prefix):
        return ["", f"![a_w cut against look-ahead]({prefix}bound_preview.png)", "",
                "![the hump: causal design against the look-ahead-0 bound]"
                f"({prefix}bound_preview_watt.png)", "", f"_Study wall time {wall:.0f} s._", ""]

    io.atomic_write_text(folder / "bound_preview.md", "\n".join(md + figures("")))
    io.atomic_write_text(Path(out) / "bound_preview.md",
                         "\n".join(md + figures("bound/preview/")))
    return {"curve": rows, "causal_cut_pct": causal_cut}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--quick", action="store_true",
                    help="2 s rides and a few iterations (tries the study; not results)")
    ap.add_argument("--preview", action="store_true",
                    help="the preview-limited bounds of the preview problem's hump at look-aheads "
                    f"{', '.join(f'{d:g}' for d in DISTANCES)} m (OUT/bound/preview/)")
    ap.add_argument("--overwrite", action="store_true",
                    help="start again: move the runs in OUT/bound aside (previous-<UTC time>/)")
    args = ap.parse_args(argv)
    try:
        if args.preview:
            run_preview(args.out, args.quick, args.overwrite)
        else:
            run(args.out, args.quick, args.overwrite)
    except ValueError as e:
        print(f"bound.py: {e}", file=sys.stderr)
        return 2
    print((args.out / ("bound_preview.md" if args.preview else "bound.md")).read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
