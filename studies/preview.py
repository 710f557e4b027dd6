"""Study: what the wheelbase preview buys, ride by ride and in time.

Takes a preview design (``--design``, by default ``studies/designs/sof_mrac_preview.toml``, the
result of ``ambujax optimize --config studies/preview.toml``) and rides the default problem's
scenarios (``studies/preview.toml``: step and Watt hump at 20 km/h, ISO 8608 class C at 60 km/h;
nominal and Table 5 loads) twice: as designed, and with its preview gain set to zero (the same
feedback, air spring and damper; the design without its feedforward). For each ride: the a_w cut
against the non-isolated ambulance and every limit's margin (1 − value / limit, %).

Writes ``OUT/preview/``: ``preview.json``, ``preview.md`` and ``preview_hump.png`` (the Watt
hump, nominal load, with and without the preview: pelvis acceleration, the largest stroke with
its limit, the largest motor force with its peak rating, and the road estimate under the front
wheels against the road the simulator drove, with the rear wheels' road and the tap that reads
it).

``--why``: the design's hump rides with each part of its MRAC augmentation changed in turn
(`ambujax.controllers.mrac.ablations`: adaptation off, faster rates, no saturation freeze,
wider projection boxes), to show which part holds the stroke; writes ``OUT/preview/why.{json,md}``.

Run: ``python studies/preview.py [--design FILE] [--out DIR] [--json] [--why]``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ambujax import design as D
from ambujax import io
from ambujax import use_float64
from ambujax.analysis import optimize as O
from ambujax.cli._common import jsonable
from ambujax.controllers import WithPreview
from ambujax.controllers.mrac import ablations
from ambujax.report.plots import save_figure

use_float64()

HERE = Path(__file__).resolve().parent
PROBLEM = HERE / "preview.toml"
DESIGN = HERE / "designs" / "sof_mrac_preview.toml"

_EVAL = eqx.filter_jit(lambda problem, p, c: problem.evaluate_design(p, c))
_RIDES = eqx.filter_jit(lambda problem, p, c: problem.rides(p, c))


def _without_preview(ctrl: WithPreview) -> WithPreview:
    return eqx.tree_at(lambda c: c.preview.gain, ctrl, jnp.zeros_like(ctrl.preview.gain))


def _judge(problem, params, ctrl) -> dict:
    _, _, aux = _EVAL(problem, params, ctrl)
    status = np.asarray(aux["status"])
    margins = -np.where(status[:, None] == 0, np.asarray(aux["g_true"]), np.nan)
    return {"reduction_a_w_pct": np.asarray(aux["reduction_a_w_pct"]),
            "a_w": np.asarray(aux["a_w"]), "margins_pct": 100.0 * margins,
            "worst_margin_pct": 100.0 * np.min(margins, axis=1),
            "binding": [D.CONSTRAINT_NAMES[int(np.argmin(m))] if np.all(np.isfinite(m))
                        else "failed" for m in margins],
            "limits_ok": bool(np.all(status == 0)
                              and np.all(margins >= float(problem.margin) - 1e-12))}


def plot_hump_rides(ax, problem, params, trajs: dict, i: int, title: str):
    """On three axes: the pelvis acceleration, the largest |stroke| with its limit and the
    largest |motor force| with its peak rating of ride `i` of each trajectory in `trajs`
    (label -> batched trajectory)."""
    t = np.arange(problem.n_steps) * problem.dt
    for k, tr in trajs.items():
        ax[0].plot(t, np.asarray(tr.pelvis_acc)[i], label=k, lw=1)
        ax[1].plot(t, 1e3 * np.max(np.abs(np.asarray(tr.stroke)[i]), axis=1), label=k)
        ax[2].plot(t, np.max(np.abs(np.asarray(tr.force)[i]), axis=1), label=k)
    motor = params.motor
    lim = 1e3 * float(motor.stroke_limit)
    ax[1].axhline(lim, color="r", ls=":", label="stroke limit")
    ax[1].axhline(lim * (1 - float(problem.margin)), color="r", ls="--", lw=0.8,
                  label="limit less the required margin")
    ax[2].axhline(float(motor.peak_force), color="r", ls=":", label="peak force rating")
    ax[0].set_ylabel("pelvis acceleration (m/s²)")
    ax[0].set_title(title)
    ax[1].set_ylabel("largest |stroke| (mm)")
    ax[1].set_title("strokes")
    ax[2].set_ylabel("largest |motor force| (N)")
    ax[2].set_title("motor forces")


def _plot(problem, params, designs, path):
    import matplotlib.pyplot as plt

    i = problem.names.index("watt@20/nominal")
    trajs = {k: _RIDES(problem, params, c) for k, c in designs.items()}
    t = np.arange(problem.n_steps) * problem.dt
    fig, ax = plt.subplots(4, 1, figsize=(9, 11), sharex=True)
    plot_hump_rides(ax, problem, params, trajs, i, "Watt hump at 20 km/h, nominal load: the "
                    "design with and without its preview feedforward")
    tr = trajs["with preview"]
    rec = tr.controller_state[1]
    road = np.asarray(tr.road)[i]
    ax[3].plot(t, 1e3 * road[:, 0], "k", lw=2, alpha=0.4, label="road under the front left wheel")
    ax[3].plot(t, 1e3 * np.asarray(rec["road"])[i, :, 0], "b--", lw=1,
               label="its estimate from the front axle's sensors")
    ax[3].plot(t, 1e3 * road[:, 2], "0.3", lw=2, alpha=0.4, label="road under the rear left wheel")
    ax[3].plot(t, 1e3 * np.asarray(rec["rear"])[i, :, 0], "m--", lw=1,
               label="the estimate read one wheelbase back")
    ax[3].set_ylabel("road height (mm)")
    ax[3].set_title("road estimate and delay line")
    finish_hump_figure(fig, ax, path)


def finish_hump_figure(fig, ax, path):
    """Time axis, grids and legends of a hump figure (its first 4 s), written to `path`."""
    ax[-1].set_xlabel("time (s)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="upper right")
    ax[0].set_xlim(0, 4)
    fig.tight_layout()
    save_figure(fig, path)


def _markdown(s) -> str:
    lines = [f"# Wheelbase preview: {s['design']}", "",
             f"Scenarios of `{s['problem']}`; a_w cut against the non-isolated ambulance; the "
             f"worst margin (1 − value / limit) over the four limits, and the limit it is; "
             f"required margin {100 * s['margin']:.0f} %.", "",
             "| ride | a_w cut, preview | worst margin | binds | a_w cut, no preview | "
             "worst margin | binds |", "|---|---:|---:|---|---:|---:|---|"]
    w, o = s["with_preview"], s["without_preview"]
    for k, name in enumerate(s["names"]):
        lines.append(f"| {name} | {w['reduction_a_w_pct'][k]:.1f} % | "
                     f"{w['worst_margin_pct'][k]:+.1f} % | {w['binding'][k]} | "
                     f"{o['reduction_a_w_pct'][k]:.1f} % | {o['worst_margin_pct'][k]:+.1f} % | "
                     f"{o['binding'][k]} |")
    lines += ["", f"Every limit with its margin: with preview {w['limits_ok']}, without "
              f"{o['limits_ok']}.", "", "![the Watt hump](preview_hump.png)", ""]
    return "\n".join(lines)


def _why(problem, params, ctrl: WithPreview, folder: Path, design: Path) -> dict:
    """The hump rides with each part of the base's adaptive law changed in turn."""
    hump = [k for k, n in enumerate(problem.names) if n.startswith("watt")]
    rows = {}
    for label, law in ablations(ctrl.base).items():
        r = _judge(problem, params, eqx.tree_at(lambda c: c.base, ctrl, law))
        rows[label] = {"rides": [problem.names[k] for k in hump],
                       **{key: [r[key][k] for k in hump] for key in (
                           "reduction_a_w_pct", "worst_margin_pct", "binding")}}
    shown = design.relative_to(HERE.parent) if design.is_absolute() and design.is_relative_to(
        HERE.parent) else design
    s = jsonable({"design": str(shown), "margin": float(problem.margin), "parts": rows})
    io.atomic_write_text(folder / "why.json", json.dumps(s, indent=1, default=float))
    lines = [f"# Which part of the MRAC augmentation holds the stroke: {shown}", "",
             "The Watt hump rides of `studies/preview.toml`, each row with one part of the "
             "adaptive law changed (`ambujax.controllers.mrac.ablations`): a_w cut (worst "
             f"margin 1 − value / limit, the limit it is); required {100 * s['margin']:.0f} %.",
             "", "| adaptive law | " + " | ".join(rows["as designed"]["rides"]) + " |",
             "|---|" + "---:|" * len(hump)]
    for label, r in rows.items():
        lines.append(f"| {label} | " + " | ".join(
            f"{a:.1f} % ({m:+.1f} %, {b})" for a, m, b in zip(
                r["reduction_a_w_pct"], r["worst_margin_pct"], r["binding"])) + " |")
    io.atomic_write_text(folder / "why.md", "\n".join(lines + [""]))
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--design", type=Path, default=DESIGN, help="the preview design file")
    ap.add_argument("--out", type=Path, default=Path("results"), help="output folder")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--why", action="store_true",
                    help="the hump rides with each part of the MRAC augmentation changed")
    args = ap.parse_args(argv)
    problem, _, run = O.problem_from_config(O.load_config(PROBLEM))
    values, ignored = D.start_values(args.design, problem.space)
    if ignored:
        raise SystemExit(f"{args.design}: variables {', '.join(ignored)} have no place in the "
                         f"preview design space of {PROBLEM.name}.")
    z = problem.space.from_values(values)
    params, ctrl = problem.space.params(z), problem.space.controller(z)
    off = _without_preview(ctrl)
    folder = args.out / "preview"
    if args.why:
        s = _why(problem, params, ctrl, folder, args.design)
        print(json.dumps(s["parts"]) if args.json else (folder / "why.md").read_text())
        return 0
    summary = {"design": str(args.design), "problem": str(PROBLEM.relative_to(HERE.parent)),
               "margin": float(problem.margin), "names": list(problem.names),
               "with_preview": _judge(problem, params, ctrl),
               "without_preview": _judge(problem, params, off)}
    _plot(problem, params, {"with preview": ctrl, "preview gain zero": off},
          folder / "preview_hump.png")
    summary = jsonable(summary)
    io.atomic_write_text(folder / "preview.json", json.dumps(summary, indent=1, default=float))
    io.atomic_write_text(folder / "preview.md", _markdown(summary))
    if args.json:
        hump = [k for k, n in enumerate(problem.names) if n.startswith("watt")]
        print(json.dumps({
            "hump_reduction_a_w_pct": [summary["with_preview"]["reduction_a_w_pct"][k]
                                       for k in hump],
            "hump_reduction_a_w_pct_without_preview": [
                summary["without_preview"]["reduction_a_w_pct"][k] for k in hump],
            "limits_ok": summary["with_preview"]["limits_ok"]}))
    else:
        print((folder / "preview.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
