"""Study: does adaptation pay? The adaptive design against the best fixed one, over the
uncertainty set.

The design problem of ``studies/uncertainty.toml`` — the default problem's scenarios, limits and
1 % margin, and 24 sampled rides of what an ambulance carries (payload 0–400 kg anywhere on the
floor, people joining, leaving and moving during the ride, air-spring rate ±30 %, sensor bias;
`ambujax.design.uncertainty`), the objective the worst ride's a_w ratio — is optimized twice
by the design optimizer:

- **adaptive**: the static output feedback with its MRAC augmentation (``sof_mrac``), all its
  tunables and the air spring free;
- **fixed**: the same structure with adaptation off (Γ = 0). With Γ = 0 the augmented controller
  *is* its baseline, bit for bit (tests/controllers/test_augmented.py), so this is the static
  output feedback (``sof``) with the air spring free, started from the best fixed design known
  (``studies/designs/sof.toml``) and from the adaptive start's baseline gain.

Both are then re-simulated on a **fresh sample** of the set (another seed, `FRESH_SEED`), with
every limit's true margin; the adaptive design is also run with its adaptation switched off, to
show what the adaptation itself does.

Writes ``OUT/adaptation/``: the two resumable optimizer run folders (``adaptive/``, ``fixed/``,
each with its ``design.toml``; interrupt and run again to continue, ``--overwrite`` moves them
aside), ``adaptation.json``,
``adaptation.md`` (per fresh ride: a_w of each design, its worst margin and binding limit) and
``adaptation_load_change.png`` (the fresh ride with the largest person joining on a smooth
road: the adaptive estimates after each load change against the weight that changed, the
tracking error with and without adaptation, the strokes of the three designs with the limit).

Run: ``python studies/adaptation.py [--json] [--out DIR] [--quick] [--oracle | --why]``;
``--json`` prints one
JSON object (``adaptive_worst_a_w``, ``fixed_worst_a_w`` in m/s², ``limits_ok`` for both, ...).
``--quick``: 4 sampled cases, 3 s rides and a few iterations, to try it; its numbers are not
results.

**The oracle bound** (``--oracle``): what the best adaptation could buy, measured as the best
*fixed* design of each ride — the static output feedback and air spring optimized for that ride
alone, knowing its load, its load changes and its spring rate (`Problem.select`), every limit
with the same margin — on the fresh rides where the worst a_w is decided (the Watt hump rides:
under the fixed design every other ride's a_w is below every hump ride's). An adaptive
controller that identified every ride's load at once would at best ride like that ride's own
fixed design. Each ride's figure is the best feasible design the optimizer found in
`ORACLE_ITER` iterations, an *upper* estimate of that ride's optimum, so their worst is an upper
estimate of what a perfect adaptation could reach on these rides: when it is 10 % or more below
the fixed design, "10 % below" is within reach of adaptation in principle; when it is not, the
bound decides nothing unless every ride's run converged. Reads the two designs kept in
``studies/designs/`` (``--fixed``, ``--adaptive``), writes ``OUT/adaptation/oracle/`` (a
resumable run folder per ride, ``oracle.json``, ``oracle.md``).

**What each part of the adaptation does** (``--why``): the adaptive design kept in
``studies/designs/`` re-ridden on the fresh sample with each part of its adaptive law changed
in turn (`ambujax.controllers.mrac.ablations`: adaptation off, faster rates, no saturation
freeze, wider projection boxes, and the dead zone and e-modification off where the design has
them): the worst a_w and the worst margin of each; writes ``OUT/adaptation/why.{json,md}``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ambujax import design as D
from ambujax import io
from ambujax.report import fmt
from ambujax import use_float64
from ambujax.analysis import optimize as O
from ambujax.cli._common import jsonable
from ambujax.controllers.mrac import ablations
from ambujax.design import uncertainty as U

use_float64()

HERE = Path(__file__).resolve().parent
PROBLEM = HERE / "uncertainty.toml"
"""The design problem: the default one over the uncertainty set."""
FIXED_STARTS = (HERE / "designs" / "sof.toml", HERE / "designs" / "sof_mrac.toml",
                HERE / "designs" / "uncertainty_sof.toml")
"""Starts of the fixed design: the best static output feedback known, the adaptive start's
baseline gain (mapped by field) and the fixed design of the last run (the best is kept)."""
FRESH_SEED = 1
"""Seed of the fresh sample both designs are judged on (the problem's own is 0)."""
SETTINGS = {"learning_rate": 0.01, "warmup": 5, "lr_decay": 0.995, "patience": 40,
            "rel_tol": 1e-3}
"""Optimizer settings of both runs (a larger step than the default problem's: its start, tuned
for two loads, breaks the stroke and thermal limits under the set's loads by 100-200 %)."""
MAX_ITER = 200
QUICK = {"cases": 4, "duration": 3.0, "changes": [0.5, 1.0], "lead_m": 8.0, "max_iter": 3}
"""``--quick``: 3 s rides, the changes at 0.5 and 1 s and the features 8 m (1.4 s) in."""
FIXED = HERE / "designs" / "uncertainty_sof.toml"
ADAPTIVE = HERE / "designs" / "uncertainty_sof_mrac.toml"
"""The two designs of the study's last full run (its record: ``studies/designs/adaptation/``),
read by ``--oracle``."""
ORACLE_ROADS = ("watt",)
"""Rides whose own best fixed design the oracle bound computes: those on these roads."""
ORACLE_SETTINGS = {"learning_rate": 0.003, "warmup": 5, "lr_decay": 0.998, "patience": 100,
                   "rel_tol": 1e-3}
"""Optimizer settings of the per-ride designs (a finer step than the study's: each starts from
the fixed design, feasible or nearly so on its ride)."""
ORACLE_ITER = 600
"""Iterations per ride. Measured (2026-12-20, fresh case 14): 150 iterations reach 0.2822 m/s²,
600 reach 0.2448 and still improve — each ride's figure is an upper estimate of its optimum."""
_GAMMAS = ("gamma_x", "gamma_r", "gamma_theta")


def _config(controller: str, quick: bool, seed: int | None = None) -> dict:
    cfg = O.load_config(PROBLEM)
    opt = {**cfg["optimize"], "controller": controller}
    unc = dict(cfg["uncertainty"])
    if controller == "sof":
        opt["start"] = [str(p) for p in FIXED_STARTS]
    scenarios = cfg["scenario"]
    if quick:
        opt["duration"] = QUICK["duration"]
        unc.update(cases=QUICK["cases"], changes=QUICK["changes"])
        scenarios = [{**sc, "lead_m": QUICK["lead_m"]} if "lead_m" in sc else sc
                     for sc in scenarios]
    if seed is not None:
        unc["seed"] = seed
    return {**cfg, "optimize": opt, "uncertainty": unc, "scenario": scenarios}


def _optimize(controller: str, folder: Path, quick: bool, overwrite: bool):
    cfg = _config(controller, quick)
    problem, settings, run = O.problem_from_config(cfg)
    settings = dataclasses.replace(settings, **SETTINGS)
    starts = run["starts"]

    def progress(rec):
        if rec["iteration"] % 20 == 0 and rec["accepted"]:
            print(f"  {controller} iteration {rec['iteration']}: objective "
                  f"{rec['objective']:.4f}, worst margin {fmt.margin_pct(rec['worst_margin'])}",
                  flush=True)

    result = O.optimize(problem, max_iter=QUICK["max_iter"] if quick else MAX_ITER,
                        settings=settings, out=folder, overwrite=overwrite,
                        resume=(folder / "run.json").is_file() and not overwrite,
                        checkpoint_every=10, progress=progress,
                        config_meta={"config": cfg, "study": "adaptation"},
                        starts=[z for _, z in starts], start_names=[n for n, _ in starts])
    io.atomic_write_text(folder / "design.toml", D.design_toml(
        problem.space.describe(result.state.z), controller=controller,
        header=f"The {'adaptive' if controller == 'sof_mrac' else 'fixed'} design of "
               "studies/adaptation.py: optimized over studies/uncertainty.toml."))
    return problem, result


_EVAL = eqx.filter_jit(lambda problem, p, c: problem.evaluate_design(p, c))
_RIDES = eqx.filter_jit(lambda problem, p, c: problem.rides(p, c))


def _no_adaptation(ctrl):
    zero = jnp.zeros(())
    return eqx.tree_at(lambda c: tuple(getattr(c, g) for g in _GAMMAS), ctrl,
                       tuple(zero for _ in _GAMMAS))


def _judge(problem, params, ctrl) -> dict:
    """Every fresh ride of `problem` under the design: a_w, its cut, the true margins."""
    _, _, aux = _EVAL(problem, params, ctrl)
    status = np.asarray(aux["status"])
    margins = -np.where(status[:, None] == 0, np.asarray(aux["g_true"]), np.nan)
    a_w = np.where(status == 0, np.asarray(aux["a_w"]), np.nan)
    worst = np.nanmin(margins, axis=1) if np.all(np.isfinite(margins)) else np.full(
        len(status), np.nan)
    binding = [D.CONSTRAINT_NAMES[int(np.nanargmin(m))] if np.all(np.isfinite(m)) else "failed"
               for m in margins]
    need = float(problem.margin)
    return {"a_w": a_w, "reduction_a_w_pct": np.asarray(aux["reduction_a_w_pct"]),
            "margins": margins, "worst_margin": worst, "binding": binding,
            "worst_a_w": float(np.max(a_w)) if np.all(np.isfinite(a_w)) else float("nan"),
            "limits_ok": bool(np.all(status == 0) and np.all(margins >= need - 1e-12)),
            "limits_held": bool(np.all(status == 0) and np.all(margins >= 0))}


def _figure_case(problem, fresh_cases) -> int:
    """The fresh ride with the largest person joining on a step or a hump (smooth after the
    event, so the load change shows): its batch index."""
    s0 = len(problem.names) - problem.uncertainty.cases
    best, best_m = None, -1.0
    for i, name in enumerate(problem.names[s0:]):
        if not name.split(": ")[1].startswith(("step", "watt")):
            continue
        joined = float(np.max(fresh_cases.schedule_mass[i][-1][1:])) if \
            fresh_cases.schedule_mass is not None else 0.0
        if "join" in fresh_cases.events[i] and joined > best_m:
            best, best_m = i, joined
    return s0 + (best if best is not None else 0)


def _plot(problem, designs, index, path, cases):
    import matplotlib.pyplot as plt

    from ambujax.report.plots import save_figure

    s0 = len(problem.names) - problem.uncertainty.cases
    trajs = {name: _RIDES(problem, p, c) for name, (p, c) in designs.items()}
    dt = problem.dt
    t = np.arange(problem.n_steps) * dt
    times = problem.uncertainty.changes
    fig, ax = plt.subplots(3, 1, figsize=(9, 9.5), sharex=True)
    st = trajs["adaptive"].controller_state
    theta = np.asarray(st.theta)[index, :, 0, :]  # (N, 3): heave N, pitch N m, roll N m
    c = index - s0
    mass = cases.schedule_mass[c]
    joined = np.array([float(np.sum(mass[j] - mass[0])) for j in range(len(mass))]) * 9.81
    step = np.zeros_like(t)
    for j, tj in enumerate(times):
        step[t >= tj] = joined[j + 1]
    # The augmentation's bias force is −Θ̂ᵀΦ with Φ = 1: its heave entry should approach the
    # weight that joined (positive) or left (negative) since the start.
    ax[0].plot(t, -theta[:, 0], label="adaptive bias force −Θ̂, heave (N)")
    ax[0].plot(t, step, "k--", label="weight change since the start (N; joined +, left −)")
    ax[0].set_ylabel("force (N)")
    ax[0].set_title(f"{problem.names[index]}: the adaptive design's load estimate")
    err = {k: np.asarray(v.controller_state.error)[index, :, 0] for k, v in trajs.items()
           if k in ("adaptive", "adaptive, Γ = 0")}
    for k, e in err.items():
        ax[1].plot(t, 1e3 * e, label=f"{k}")
    ax[1].set_ylabel("heave tracking error (mm)")
    ax[1].set_title("tracking error against the reference model (heave)")
    for k, v in trajs.items():
        ax[2].plot(t, 1e3 * np.max(np.abs(np.asarray(v.stroke)[index]), axis=1), label=k)
    lim = 1e3 * float(problem.space.base.motor.stroke_limit)
    ax[2].axhline(lim, color="r", ls=":", label="stroke limit")
    ax[2].axhline(lim * (1 - float(problem.margin)), color="r", ls="--", lw=0.8,
                  label="limit less the required margin")
    ax[2].set_ylabel("largest |stroke| of the four (mm)")
    ax[2].set_xlabel("time (s)")
    ax[2].set_title("strokes")
    for a in ax:
        for tj in times:
            a.axvline(tj, color="0.6", lw=0.8)
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="best")
    fig.tight_layout()
    save_figure(fig, path)


def _markdown(summary, names) -> str:
    a, f, a0 = (summary["fresh"][k] for k in ("adaptive", "fixed", "adaptive_gamma0"))
    lines = [
        "# Does adaptation pay? Adaptive against fixed over the uncertainty set", "",
        f"Problem: `{summary['problem']}` ({summary['cases']} sampled rides beside the "
        f"nominal scenarios, objective the worst ride's a_w ratio, every limit "
        f"{100 * summary['margin']:.0f} % inside its rating). Judged on a fresh sample "
        f"(seed {summary['fresh_seed']}).", "",
        "| | adaptive (sof_mrac) | fixed (Γ = 0, sof) | adaptive design, Γ = 0 |",
        "|---|---:|---:|---:|",
        f"| worst a_w (m/s²) | {a['worst_a_w']:.4f} | {f['worst_a_w']:.4f} | "
        f"{a0['worst_a_w']:.4f} |",
        f"| worst margin (%) | {100 * np.nanmin(a['worst_margin']):.1f} | "
        f"{100 * np.nanmin(f['worst_margin']):.1f} | {100 * np.nanmin(a0['worst_margin']):.1f} |",
        f"| every limit with its margin | {'yes' if a['limits_ok'] else 'no'} | "
        f"{'yes' if f['limits_ok'] else 'no'} | {'yes' if a0['limits_ok'] else 'no'} |",
        f"| optimized objective (worst ratio, design set) | {summary['adaptive']['objective']:.4f}"
        f" | {summary['fixed']['objective']:.4f} | |", "",
        f"Adaptive worst a_w {summary['adaptive_worst_a_w']:.4f} m/s² against fixed "
        f"{summary['fixed_worst_a_w']:.4f} m/s²: {summary['improvement_pct']:+.1f} % "
        "(negative: the adaptive design is better).", "",
        "## Every fresh ride", "",
        "| ride | a_w adaptive | a_w fixed | a_w adaptive Γ = 0 | worst margin adaptive | "
        "worst margin fixed | binding (adaptive / fixed) |",
        "|---|---:|---:|---:|---:|---:|---|"]
    for i, n in enumerate(names):
        lines.append(f"| {n} | {a['a_w'][i]:.4f} | {f['a_w'][i]:.4f} | {a0['a_w'][i]:.4f} | "
                     f"{100 * a['worst_margin'][i]:.1f} % | {100 * f['worst_margin'][i]:.1f} % | "
                     f"{a['binding'][i]} / {f['binding'][i]} |")
    lines += ["", "![load change](adaptation_load_change.png)", ""]
    return "\n".join(lines)


def _design_of(path: Path, problem):
    z = D.design_point(path, problem.space)
    return z, problem.space.params(z), problem.space.controller(z)


def oracle(out: Path, quick: bool = False, overwrite: bool = False, fixed: Path = FIXED,
           adaptive: Path = ADAPTIVE) -> dict:
    """The oracle bound (module docstring): every fresh hump ride's own best fixed design."""
    folder = out / "adaptation" / "oracle"
    t0 = time.perf_counter()
    fresh, _, _ = O.problem_from_config(_config("sof", quick, FRESH_SEED))
    fresh_a, _, _ = O.problem_from_config(_config("sof_mrac", quick, FRESH_SEED))
    z_f, p_f, c_f = _design_of(fixed, fresh)
    _, p_a, c_a = _design_of(adaptive, fresh_a)
    judged = {"fixed": _judge(fresh, p_f, c_f), "adaptive": _judge(fresh_a, p_a, c_a)}
    settings = dataclasses.replace(O.ALSettings(), **ORACLE_SETTINGS)
    rides = [i for i, n in enumerate(fresh.names)
             if n.split(": ")[-1].split("@")[0] in ORACLE_ROADS]
    rows = []
    for i in rides:
        name = fresh.names[i]
        print(f"the best fixed design of {name} alone...", file=sys.stderr, flush=True)
        # One compiled program for every ride: the rides' problems differ only in their
        # (static) name, so each runs under the same one (the record keeps the real name).
        one = dataclasses.replace(fresh.select([i]), names=("one ride",))
        result = O.optimize(one, max_iter=QUICK["max_iter"] if quick else ORACLE_ITER,
                            settings=settings, out=folder / f"ride_{i:02d}", overwrite=overwrite,
                            resume=(folder / f"ride_{i:02d}" / "run.json").is_file()
                            and not overwrite, checkpoint_every=10,
                            config_meta={"study": "adaptation --oracle", "ride": name,
                                         "start": str(fixed)}, starts=[z_f],
                            start_names=[fixed.name])
        z = result.state.z
        own = _judge(one, one.space.params(z), one.space.controller(z))
        rows.append({"ride": name, "index": i, "fixed_a_w": float(judged["fixed"]["a_w"][i]),
                     "adaptive_a_w": float(judged["adaptive"]["a_w"][i]),
                     "fixed_worst_margin": float(judged["fixed"]["worst_margin"][i]),
                     "own_a_w": float(own["a_w"][0]),
                     "own_worst_margin": float(own["worst_margin"][0]),
                     "own_binding": own["binding"][0], "own_limits_ok": own["limits_ok"],
                     "iterations": len(result.history), "stop": result.final.get("stop")})
    # A ride without a design of its own inside the limits has no estimate of its optimum, and
    # leaving it out would lower the worst: then there is no bound (NaN).
    bound = (max(r["own_a_w"] for r in rows) if rows and all(r["own_limits_ok"] for r in rows)
             else float("nan"))
    fixed_worst = judged["fixed"]["worst_a_w"]
    summary = jsonable({
        "fixed_design": str(fixed.relative_to(HERE.parent)),
        "adaptive_design": str(adaptive.relative_to(HERE.parent)), "fresh_seed": FRESH_SEED,
        "quick": quick, "roads": list(ORACLE_ROADS),
        "fixed_worst_a_w": fixed_worst, "adaptive_worst_a_w": judged["adaptive"]["worst_a_w"],
        "oracle_worst_a_w": bound,
        "oracle_gain_pct": 100.0 * (1.0 - bound / fixed_worst),
        "target_a_w": 0.9 * fixed_worst,
        "target_within_bound": bool(bound <= 0.9 * fixed_worst),  # False for NaN
        "all_converged": all(r["stop"] == "converged" for r in rows),
        "rides": rows, "wall_time_s": time.perf_counter() - t0})
    io.atomic_write_text(folder / "oracle.json", json.dumps(summary, indent=1, default=float))
    io.atomic_write_text(folder / "oracle.md", _oracle_markdown(summary))
    return summary


def _oracle_markdown(s: dict) -> str:
    lines = [
        "# The oracle bound: each ride's own best fixed design", "",
        f"Fresh sample (seed {s['fresh_seed']}) of `studies/uncertainty.toml`; the rides on "
        f"{', '.join(s['roads'])}, where the worst a_w is decided. For each, the static output "
        "feedback and air spring optimized for that ride alone (its load, load changes and "
        f"spring rate known), from the fixed design `{s['fixed_design']}`, every limit 1 % "
        f"inside its rating; at most {ORACLE_ITER} iterations per ride. Margin = 1 − value / "
        "limit. A ride's own figure is the best design found: an upper estimate of its "
        "optimum.", "",
        "| ride | a_w fixed (m/s²) | a_w adaptive (m/s²) | a_w, its own fixed design (m/s²) | "
        "own design's worst margin | binds | iterations, stop |",
        "|---|---:|---:|---:|---:|---|---|"]
    for r in s["rides"]:
        lines.append(f"| {r['ride']} | {r['fixed_a_w']:.4f} | {r['adaptive_a_w']:.4f} | "
                     f"{r['own_a_w']:.4f} | {100 * r['own_worst_margin']:.1f} % | "
                     f"{r['own_binding']} | {r['iterations']}, {r['stop']} |")
    lines += ["", f"Worst a_w over the fresh sample: fixed design {s['fixed_worst_a_w']:.4f} "
              f"m/s², adaptive design {s['adaptive_worst_a_w']:.4f} m/s². The worst of the "
              f"rides' own best fixed designs — an upper estimate of the most a perfect "
              f"adaptation could reach — is {s['oracle_worst_a_w']:.4f} m/s², "
              f"{s['oracle_gain_pct']:.1f} % below the fixed design; 10 % below it is "
              f"{s['target_a_w']:.4f} m/s², "
              + ("within reach in principle." if s["target_within_bound"] else
                 "below this estimate: " + (
                     "every ride's run converged, so no adaptation of this structure reaches it "
                     "on these rides." if s["all_converged"] else
                     "not every ride's run converged, so this decides nothing.")), ""]
    if s["quick"]:
        lines += ["**Quick run (`--quick`): these numbers are not results.**", ""]
    return "\n".join(lines)


def why(out: Path, quick: bool = False, adaptive: Path = ADAPTIVE) -> dict:
    """The adaptive design on the fresh sample with each part of its law changed in turn
    (module docstring); writes ``OUT/adaptation/why.{json,md}``."""
    problem, _, _ = O.problem_from_config(_config("sof_mrac", quick, FRESH_SEED))
    z = D.design_point(adaptive, problem.space)
    params, ctrl = problem.space.params(z), problem.space.controller(z)
    rows = {}
    for label, law in ablations(ctrl).items():
        r = _judge(problem, params, law)
        k = int(np.nanargmax(r["a_w"])) if np.any(np.isfinite(r["a_w"])) else 0
        rows[label] = {"worst_a_w": r["worst_a_w"], "worst_ride": problem.names[k],
                       "worst_margin_pct": 100.0 * float(np.nanmin(r["worst_margin"])),
                       "limits_ok": r["limits_ok"]}
    s = jsonable({"design": str(adaptive.relative_to(HERE.parent)) if adaptive.is_relative_to(
        HERE.parent) else str(adaptive), "fresh_seed": FRESH_SEED, "quick": quick,
        "margin": float(problem.margin), "parts": rows})
    folder = out / "adaptation"
    io.atomic_write_text(folder / "why.json", json.dumps(s, indent=1, default=float))
    lines = [f"# What each part of the adaptation does: {s['design']}", "",
             f"The fresh sample (seed {FRESH_SEED}) of `studies/uncertainty.toml`; each row "
             "changes one part of the adaptive law (`ambujax.controllers.mrac.ablations`). "
             "Worst margin = the smallest 1 − value / limit over every ride and limit; "
             f"required {100 * s['margin']:.0f} %.", "",
             "| adaptive law | worst a_w (m/s²) | on the ride | worst margin | every limit with "
             "its margin |", "|---|---:|---|---:|---|"]
    for label, r in rows.items():
        lines.append(f"| {label} | {r['worst_a_w']:.4f} | {r['worst_ride']} | "
                     f"{r['worst_margin_pct']:+.1f} % | {'yes' if r['limits_ok'] else 'no'} |")
    io.atomic_write_text(folder / "why.md", "\n".join(lines + [""]))
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("results"), help="output folder")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--quick", action="store_true", help="a short try; not results")
    ap.add_argument("--overwrite", action="store_true",
                    help="move earlier runs aside and start again")
    ap.add_argument("--oracle", action="store_true",
                    help="the oracle bound: each fresh hump ride's own best fixed design "
                    "(OUT/adaptation/oracle/)")
    ap.add_argument("--fixed", type=Path, default=FIXED, help="fixed design, for --oracle")
    ap.add_argument("--adaptive", type=Path, default=ADAPTIVE,
                    help="adaptive design, for --oracle and --why")
    ap.add_argument("--why", action="store_true",
                    help="the adaptive design with each part of its law changed in turn "
                    "(OUT/adaptation/why.md)")
    args = ap.parse_args(argv)
    if args.why:
        s = why(args.out, args.quick, args.adaptive.resolve())
        print(json.dumps(s["parts"]) if args.json else
              (args.out / "adaptation" / "why.md").read_text())
        return 0
    if args.oracle:
        s = oracle(args.out, args.quick, args.overwrite, args.fixed.resolve(),
                   args.adaptive.resolve())
        if args.json:
            print(json.dumps({k: s[k] for k in (
                "fixed_worst_a_w", "adaptive_worst_a_w", "oracle_worst_a_w", "oracle_gain_pct",
                "target_a_w", "target_within_bound", "all_converged", "quick")}))
        else:
            print((args.out / "adaptation" / "oracle" / "oracle.md").read_text())
        return 0
    folder = args.out / "adaptation"
    t0 = time.perf_counter()
    runs = {}
    for name, controller in (("adaptive", "sof_mrac"), ("fixed", "sof")):
        print(f"optimizing the {name} design ({controller}) over the uncertainty set...",
              file=sys.stderr, flush=True)
        runs[name] = _optimize(controller, folder / name, args.quick, args.overwrite)
    print("judging both on a fresh sample...", file=sys.stderr, flush=True)
    fresh, fresh_run = {}, {}
    designs = {}
    for name, controller in (("adaptive", "sof_mrac"), ("fixed", "sof")):
        problem, _, run = O.problem_from_config(_config(controller, args.quick, FRESH_SEED))
        z = runs[name][1].state.z
        fresh_run[name] = problem
        designs[name] = (problem.space.params(z), problem.space.controller(z))
    pa = fresh_run["adaptive"]
    fresh["adaptive"] = _judge(pa, *designs["adaptive"])
    fresh["fixed"] = _judge(fresh_run["fixed"], *designs["fixed"])
    p_a, c_a = designs["adaptive"]
    fresh["adaptive_gamma0"] = _judge(pa, p_a, _no_adaptation(c_a))
    n_roads = len({(sc["road"], sc["speed_kmh"]) for sc in run["scenarios"]})
    cases = U.sample(pa.uncertainty, n_roads, pa.space.base)  # the fresh draw, again
    index = _figure_case(pa, cases)
    _plot(pa, {"adaptive": (p_a, c_a), "adaptive, Γ = 0": (p_a, _no_adaptation(c_a)),
               "fixed": designs["fixed"]}, index, folder / "adaptation_load_change.png", cases)
    summary = {
        "problem": str(PROBLEM.relative_to(HERE.parent)), "quick": args.quick,
        "cases": pa.uncertainty.cases, "margin": float(pa.margin), "fresh_seed": FRESH_SEED,
        "uncertainty": dataclasses.asdict(pa.uncertainty),
        "adaptive_worst_a_w": fresh["adaptive"]["worst_a_w"],
        "fixed_worst_a_w": fresh["fixed"]["worst_a_w"],
        "limits_ok": {"adaptive": fresh["adaptive"]["limits_ok"],
                      "fixed": fresh["fixed"]["limits_ok"]},
        "improvement_pct": 100.0 * (fresh["adaptive"]["worst_a_w"]
                                    / fresh["fixed"]["worst_a_w"] - 1.0),
        "adaptive_gamma0_worst_a_w": fresh["adaptive_gamma0"]["worst_a_w"],
        "figure_ride": pa.names[index],
        **{name: {"objective": r.final["objective"], "margin_met": r.final["margin_met"],
                  "iterations": len(r.history), "stop": r.final.get("stop"),
                  "wall_time_s": r.wall_time_s,
                  "design": {k: v["value"] for k, v in p.space.describe(r.state.z).items()}}
           for name, (p, r) in runs.items()},
        "fresh": {k: {kk: (vv.tolist() if isinstance(vv, np.ndarray) else vv)
                      for kk, vv in v.items()} for k, v in fresh.items()},
        "names": list(pa.names), "wall_time_s": time.perf_counter() - t0}
    summary = jsonable(summary)
    io.atomic_write_text(folder / "adaptation.json", json.dumps(summary, indent=1, default=float))
    io.atomic_write_text(folder / "adaptation.md", _markdown(
        {**summary, "fresh": fresh}, pa.names))
    if args.json:
        print(json.dumps({k: summary[k] for k in (
            "adaptive_worst_a_w", "fixed_worst_a_w", "limits_ok", "improvement_pct",
            "adaptive_gamma0_worst_a_w", "cases", "fresh_seed", "quick")}))
    else:
        print((folder / "adaptation.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
