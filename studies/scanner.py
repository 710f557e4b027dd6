"""Study: what a look-ahead road scanner buys beyond the wheelbase preview.

The wheelbase preview (``studies/preview.toml``) knows the road only once the front axle has
met it. A production active suspension with road scanning measures the road some metres ahead
(`ambujax.sensors.RoadScanner`); ``studies/scanner.toml`` is the same design problem with the
controller ``sof_mrac_scan``: the same output feedback, MRAC augmentation and air spring, its
preview fed by a scanner 2 m ahead of the front axle (2 mm r.m.s. noise, lost 2 % of the time
in 0.1 s bursts) with 14 more taps that use what the scanner adds.

Steps:

1. ``--map`` (once): the scanner design's first version, ``studies/designs/sof_mrac_scan.toml``:
   the wheelbase-preview design (``studies/designs/sof_mrac_preview.toml``) with each preview
   gain moved to the tap that reads the same place on the road, the new taps' gains zero.
2. The optimization of ``studies/scanner.toml`` from that design (``OUT/scanner/run``,
   resumable: interrupt and run again), its design written to ``OUT/scanner/design.toml``.
   ``--design FILE`` skips it and judges that file.
3. The design judged on the problem's rides (a_w cut against the non-isolated ambulance, every
   limit's margin = 1 − value / limit), and again with other scanners under the same gains —
   ideal readings, more noise, more and longer dropouts — beside the wheelbase-preview design
   on its own problem.

Writes ``OUT/scanner/``: ``scanner.json``, ``scanner.md``, ``scanner_hump.png`` (the Watt
hump at nominal load: the scanner design against the wheelbase preview in time) and
``scanner_lookahead.png`` (the hump's a_w cut against the look-ahead beyond the front axle: the
two designs beside the preview-limited bound of ``studies/designs/bound_preview/``).

Run: ``python studies/scanner.py [--out DIR] [--design FILE] [--iterations N] [--json]``;
``python studies/scanner.py --map`` rewrites the start design.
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
from ambujax.report import fmt
from ambujax import params as P
from ambujax import use_float64
from ambujax.analysis import optimize as O
from ambujax.cli._common import jsonable
from ambujax.controllers import preview as PV
from ambujax.report.plots import save_figure
from ambujax.sensors import RoadScanner

use_float64()

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import preview as _preview  # noqa: E402  (the wheelbase-preview study: its judge)

PROBLEM = HERE / "scanner.toml"
DESIGN = HERE / "designs" / "sof_mrac_scan.toml"
PREVIEW_PROBLEM = HERE / "preview.toml"
PREVIEW_DESIGN = HERE / "designs" / "sof_mrac_preview.toml"
BOUND = HERE / "designs" / "bound_preview" / "bound_preview.json"
"""The preview-limited bound's record (``python studies/bound.py --preview``)."""
SCANNERS = {
    "as designed (2 mm, 2 % lost in 0.1 s bursts)": PV.SCANNER,
    "ideal (no noise, never lost)": RoadScanner(distance=PV.SCANNER.distance),
    "5 mm noise": eqx.tree_at(lambda s: s.noise, PV.SCANNER, 0.005),
    "10 % lost in 0.1 s bursts": eqx.tree_at(lambda s: s.dropout, PV.SCANNER, 0.10),
    "10 % lost in 0.5 s bursts": eqx.tree_at(lambda s: (s.dropout, s.burst), PV.SCANNER,
                                             (0.10, 0.5)),
}
"""The scanners the tuned design is ridden with (the same gains; the first is the one it was
tuned with)."""


def _tap_columns(rear_leads, front_delays) -> dict:
    """(alpha, beta) of each tap -> its two gain columns (left, right)."""
    alpha, beta = PV._taps(rear_leads, front_delays)
    return {(float(a), round(float(b), 6)): (2 * j, 2 * j + 1)
            for j, (a, b) in enumerate(zip(alpha, beta))}


def map_design(path=DESIGN) -> Path:
    """Write the scanner design's first version (module docstring, step 1)."""
    # The scanner problem's space (its file starts from the design this writes).
    space = D.DesignSpace(D.default_variables(controller="sof_mrac_scan"), P.Params(),
                          controller_name="sof_mrac_scan")
    values, ignored = D.start_values(PREVIEW_DESIGN, space)
    assert ignored == ["sof_mrac_preview.preview_gain"], ignored
    _, old = D.read_design(PREVIEW_DESIGN)
    g_old = old["sof_mrac_preview.preview_gain"]
    old_cols = _tap_columns(PV.REAR_LEADS, PV.FRONT_DELAYS)
    new_cols = _tap_columns(PV.REAR_LEADS + PV.SCAN_REAR_LEADS,
                            PV.FRONT_DELAYS + tuple(-x for x in PV.SCAN_FRONT_LEADS))
    name = "sof_mrac_scan.preview_gain"
    g_new = np.zeros(space.spec.tunable("preview_gain").shape)
    for tap, cols in old_cols.items():
        g_new[:, list(new_cols[tap])] = g_old[:, list(cols)]
    values[name] = g_new
    z = space.from_values(values)
    io.atomic_write_text(path, D.design_toml(
        space.describe(z), controller=space.controller_name,
        header=f"The road-scanner design, first version (python studies/scanner.py --map): "
               f"{PREVIEW_DESIGN.relative_to(HERE.parent)} with each preview gain on the tap "
               "that reads the same place on the road; the 14 new taps' gains zero."))
    return path


def _optimize(out: Path, iterations: int | None):
    cfg = O.load_config(PROBLEM)
    folder = out / "run"

    def progress(rec):
        if rec["iteration"] % 20 == 0 and rec["accepted"]:
            print(f"  scanner iteration {rec['iteration']}: objective {rec['objective']:.4f}, "
                  f"worst margin {fmt.margin_pct(rec['worst_margin'])}", flush=True)

    problem, result, _ = O.optimize_config(
        cfg, max_iter=iterations, out=folder, resume=(folder / "run.json").is_file(),
        progress=progress)
    path = out / "design.toml"
    io.atomic_write_text(path, D.design_toml(
        problem.space.describe(result.state.z), controller=problem.space.controller_name,
        header="The road-scanner design: python studies/scanner.py (studies/scanner.toml)."))
    return path


def _point(problem_file, design, scenarios=None):
    cfg = O.load_config(problem_file)
    if scenarios is not None:
        cfg = {**cfg, "scenario": scenarios}
    problem, _, _ = O.problem_from_config(cfg)
    z = D.design_point(design, problem.space)
    return problem, problem.space.params(z), problem.space.controller(z)


def _plot(problem, params, ctrl, p_problem, p_params, p_ctrl, path):
    import matplotlib.pyplot as plt

    i = next(k for k, n in enumerate(problem.names) if n.startswith("watt@20/nominal"))
    trajs = {"road scanner 2 m ahead": _preview._RIDES(problem, params, ctrl),
             "wheelbase preview": _preview._RIDES(p_problem, p_params, p_ctrl)}
    fig, ax = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    _preview.plot_hump_rides(ax, problem, params, trajs, i, "Watt hump at 20 km/h, nominal "
                             "load: road scanner against wheelbase preview")
    _preview.finish_hump_figure(fig, ax, path)


def _lookahead_plot(summary, path):
    """The hump's a_w cut against the look-ahead: the bound's curve and the two designs."""
    import matplotlib.pyplot as plt

    names = summary["names"]
    rides = summary["rides"]
    scan = rides[next(k for k in rides if k.startswith("scanner, as designed"))]
    wheel = rides[next(k for k in rides if k.startswith("wheelbase preview"))]
    distance = float(PV.SCANNER.distance)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for load, colour, word in (("nominal", "C0", "nominal"), ("table5", "C1", "Table 5")):
        k = next(j for j, n in enumerate(names) if n.startswith(f"watt@20/{load}"))
        if BOUND.is_file():
            curve = json.loads(BOUND.read_text())["curve"]
            d = [c["preview_m"] for c in curve]
            cut = [next(v for n, v in c["cut"].items() if n.startswith(f"watt@20/{load}"))
                   for c in curve]
            ax.plot(d, cut, "--", color=colour, marker=".",
                    label=f"preview-limited bound, {word} load")
        ax.plot([0.0, distance], [wheel["reduction_a_w_pct"][k], scan["reduction_a_w_pct"][k]],
                "-", color=colour, marker="o",
                label=f"designs (wheelbase preview, scanner), {word} load")
    ax.set_xlabel("look-ahead beyond the front axle (m)")
    ax.set_ylabel("a_w cut on the Watt hump (%)")
    ax.set_title("Watt hump at 20 km/h: comfort against look-ahead")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    save_figure(fig, path)


def _markdown(s) -> str:
    names = s["names"]
    lines = [f"# Road scanner against wheelbase preview: {s['design']}", "",
             f"Scenarios of `{s['problem']}`; a_w cut against the non-isolated ambulance; the "
             "worst margin (1 − value / limit) over the four limits and the limit it is; "
             f"required margin {100 * s['margin']:.0f} %. The scanner's rows ride the same "
             "gains with other scanners.", "",
             "| design | " + " | ".join(names) + " | every limit with its margin |",
             "|---|" + "---:|" * len(names) + "---|"]
    for label, r in s["rides"].items():
        cells = [f"{a:.1f} % ({m:+.1f} %, {b})" for a, m, b in
                 zip(r["reduction_a_w_pct"], r["worst_margin_pct"], r["binding"])]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {r['limits_ok']} |")
    lines += ["", "Each cell: a_w cut (worst margin, the limit it is).", "",
              "![the Watt hump](scanner_hump.png)", "",
              "![comfort against look-ahead](scanner_lookahead.png)", "",
              "The bound (`studies/designs/bound_preview/`) is the most any controller with that "
              "look-ahead could give on the hump under the same limits (its rides have a 6 m "
              "run-up; with a 1 m run-up its 0 m figures were the same).", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("results"), help="output folder")
    ap.add_argument("--design", type=Path, help="judge this scanner design (no optimization)")
    ap.add_argument("--iterations", type=int, help="optimizer iterations (default: the file's)")
    ap.add_argument("--map", action="store_true", help="rewrite the start design and stop")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if args.map:
        print(f"wrote {map_design()}")
        return 0
    folder = args.out / "scanner"
    design = args.design or _optimize(folder, args.iterations)
    problem, params, ctrl = _point(PROBLEM, design)
    rides = {}
    for label, scanner in SCANNERS.items():
        c = eqx.tree_at(lambda c: c.preview.scanner, ctrl, scanner)
        rides[f"scanner, {label}"] = _preview._judge(problem, params, c)
    # The wheelbase preview on the same rides (its own problem's, with the scanner's run-up).
    p_problem, p_params, p_ctrl = _point(PREVIEW_PROBLEM, PREVIEW_DESIGN,
                                         O.load_config(PROBLEM)["scenario"])
    assert p_problem.names == problem.names
    rides["wheelbase preview (studies/designs/sof_mrac_preview.toml)"] = _preview._judge(
        p_problem, p_params, p_ctrl)
    summary = jsonable({"design": str(design), "problem": str(PROBLEM.relative_to(HERE.parent)),
                        "margin": float(problem.margin), "names": list(problem.names),
                        "rides": rides})
    _plot(problem, params, ctrl, p_problem, p_params, p_ctrl, folder / "scanner_hump.png")
    _lookahead_plot(summary, folder / "scanner_lookahead.png")
    io.atomic_write_text(folder / "scanner.json", json.dumps(summary, indent=1, default=float))
    io.atomic_write_text(folder / "scanner.md", _markdown(summary))
    if args.json:
        hump = [k for k, n in enumerate(problem.names) if n.startswith("watt")]
        print(json.dumps({label: {"hump_reduction_a_w_pct": [r["reduction_a_w_pct"][k]
                                                             for k in hump],
                                  "limits_ok": r["limits_ok"]}
                          for label, r in summary["rides"].items()}))
    else:
        print((folder / "scanner.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
