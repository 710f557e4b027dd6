"""Study: tune the AVI hardware and the controller together, inside the motor limits.

Runs the design optimization of ``studies/design.toml`` (or a shorter version with
``--max-iter``) from its starts to its convergence test, checks the design's robustness
(`ambujax.analysis.robustness`), then writes under ``OUT/optimize/``: ``design.toml`` and ``design.json`` (the
optimized design), ``convergence.png``, ``time_histories.png`` (the rides of the non-isolated
ambulance, the paper's design and the optimized one), ``optimized_design.md`` (the paper's
design, the initial and the optimized one in every scenario, every limit's margin, the
optimized design with its adaptation off, the robustness check, the non-causal bound of the
problem from ``studies/designs/bound.json``) and ``log.jsonl`` /
``checkpoints/`` (the run can be resumed with ``--resume``). ``OUT/optimize/`` follows the
run-folder rules of `ambujax.analysis.optimize`: if it holds an earlier run, pass ``--resume`` to continue
it or ``--overwrite`` to move it into ``OUT/optimize/previous-<UTC time>/`` and start again.

Run: ``python studies/optimize_design.py [--out DIR] [--max-iter N] [--resume | --overwrite]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ambujax.analysis import optimize as O
from ambujax.analysis import robustness as R
from ambujax import controllers
from ambujax.report import fmt
from ambujax.report import optimize as report_optimize
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)

HERE = Path(__file__).resolve().parent
PAPER = "paper's design (MRAC)"
"""The source paper's design: its hardware and its MRAC (λ = 0.5 Hz, ζ = 1, its adaptation
rates; `ambujax.controllers.get("mrac")` at its defaults), ridden on the design problem's rides
beside the optimized design."""
BOUND = HERE / "designs" / "bound.json"
"""The non-causal bound of the default problem (``python studies/bound.py``, its
``bound/bound.json``), set beside the optimized design in the report."""


def run(out: Path, max_iter: int | None = None, resume: bool = False,
        config: Path = HERE / "design.toml", duration: float | None = None,
        overwrite: bool = False, robustness: bool = True) -> dict:
    cfg = O.load_config(config)
    if duration is not None:
        cfg.setdefault("optimize", {})["duration"] = duration
    folder = Path(out) / "optimize"

    def progress(rec):
        if rec["iteration"] % 10 == 0 or not rec["accepted"]:
            state = (f"objective {rec['objective']:.4f}, worst {fmt.MARGIN_ASCII} "
                     f"{fmt.margin_pct(rec['worst_margin'])}" if rec["accepted"]
                     else "trial step rejected")
            print(f"  iteration {rec['iteration']:4d}: {state}", flush=True)

    problem, result, opts = O.optimize_config(
        cfg, max_iter=max_iter, out=folder, resume=resume, overwrite=overwrite,
        progress=progress, status=lambda message: print(f"  {message}", flush=True))
    names = opts["names"]
    rows = None
    if robustness:
        print("  robustness check of the optimized design...", flush=True)
        t0 = time.perf_counter()
        rows = R.check_design(problem, result.state.z)
        print(f"  robustness check done in {time.perf_counter() - t0:.1f} s", flush=True)
    bound = None
    if BOUND.is_file():  # the committed non-causal bound of the default problem
        bound = (json.loads(BOUND.read_text()), str(BOUND.relative_to(HERE.parent)))
    print("  riding the paper's design, the initial and the optimized one (and the "
          "optimized one with its adaptation off) for the report...", flush=True)
    base = problem.space.base
    paper = {PAPER: (base, controllers.get("mrac").make(base))}
    t0 = time.perf_counter()
    summary = report_optimize.write_results(problem, result, folder, names, robustness=rows,
                                            bound=bound, compare=paper)
    print(f"  report written in {time.perf_counter() - t0:.1f} s", flush=True)
    return summary


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--max-iter", type=int, default=None)
    ap.add_argument("--duration", type=float, default=None)
    again = ap.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true")
    again.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    run(args.out, args.max_iter, args.resume, duration=args.duration, overwrite=args.overwrite)
    print(f"report: {args.out / 'optimize' / 'optimized_design.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
