"""Re-judge the kept designs: every design in ``studies/designs/*.toml`` on a design problem
(by default ``studies/design.toml``'s: the six default rides, 8 s at 1 kHz, the a_w objective;
``--config studies/uncertainty.toml`` for the uncertainty set), ride by ride: the a_w cut
against the non-isolated ambulance and every limit's margin. Each design is judged with its own
controller on the config's rides, limits, margin and objective.

Run it after a change to the model or to the roads, once on the tree before the change and once
after, to see how the kept designs' figures move:

``python studies/rejudge_designs.py [--config FILE] [--out FILE.json] [DESIGN ...]`` (about a
minute per design on two cores; ``PYTHONPATH=<other tree>`` judges with another version of
ambujax). Prints one table and writes the same figures as JSON (`ambujax.io.write_json`,
atomically).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ambujax import design as D
from ambujax import io, use_float64
from ambujax.analysis import optimize as O
from ambujax.analysis.sensitivity import read_design_file

HERE = Path(__file__).resolve().parent
DESIGNS = HERE / "designs"


def judge(path: Path, config: Path) -> dict:
    """The design file `path` on the problem of `config`: objective, whether every limit holds
    (and with the config's margin), and per ride its a_w cut (%), stroke, commanded force and
    r.m.s. force and its worst margin (a fraction; NaN for a failed ride)."""
    controller, _ = read_design_file(path)
    cfg = O.load_config(config)
    cfg["optimize"] = {**cfg.get("optimize", {}), "controller": controller}
    cfg["optimize"].pop("start", None)
    problem, _, _ = O.problem_from_config(cfg, status=lambda line: None)
    check = D.final_check(problem, D.design_point(path, problem.space))
    per = check["per_scenario"]
    names = list(problem.names)
    rides = {}
    for i, name in enumerate(names):
        rides[name] = {"a_w_cut_pct": float(per["reduction_a_w_pct"][i]),
                       "a_w": float(per["a_w"][i]),
                       "max_stroke_m": float(per["max_stroke"][i]),
                       "max_force_cmd_N": float(per["max_force_cmd"][i]),
                       "rms_force_N": float(per["rms_force"][i]),
                       "worst_margin": float(np.min(check["margins"][i]))}
    return {"design": path.name, "controller": controller, "objective": check["objective"],
            "limits_held": check["all_satisfied"], "margin_met": check["margin_met"],
            "rides": rides}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=HERE / "design.toml",
                    help="design problem (default: studies/design.toml)")
    ap.add_argument("--out", type=Path, default=None, help="JSON file to write")
    ap.add_argument("designs", nargs="*", type=Path,
                    help="design files (default: every studies/designs/*.toml)")
    args = ap.parse_args(argv)
    use_float64()
    paths = args.designs or sorted(DESIGNS.glob("*.toml"))
    results = []
    for path in paths:
        r = judge(path, args.config)
        results.append(r)
        print(f"{r['design']:28s} objective {r['objective']:.4f}  limits held "
              f"{r['limits_held']!s:5s}  1 % margin {r['margin_met']!s:5s}")
        for name, ride in r["rides"].items():
            print(f"    {name:28s} a_w cut {ride['a_w_cut_pct']:6.1f} %  stroke "
                  f"{1e3 * ride['max_stroke_m']:6.1f} mm  force {ride['max_force_cmd_N']:7.1f} N  "
                  f"rms {ride['rms_force_N']:6.1f} N  worst margin {ride['worst_margin']:+.3f}")
        sys.stdout.flush()
    if args.out is not None:
        config = args.config.resolve()
        shown = config.relative_to(Path.cwd()) if config.is_relative_to(Path.cwd()) else config
        io.write_json(args.out, {"config": str(shown), "designs": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
