"""Study: tune the AVI hardware and the MRAC together, inside the motor limits.

Runs the design optimization of ``studies/design.toml`` (or a shorter version with
``--max-iter``), then writes under ``OUT/optimize/``: ``design.toml`` and ``design.json`` (the
optimized design), ``convergence.png``, ``optimized_design.md`` (the paper's design against the
optimized one in every scenario, every constraint's margin) and ``log.jsonl`` /
``checkpoints/`` (the run can be resumed with ``--resume``). ``OUT/optimize/`` follows the
run-folder rules of `ambujax.analysis.optimize`: if it holds an earlier run, pass ``--resume`` to continue
it or ``--overwrite`` to move it into ``OUT/optimize/previous-<UTC time>/`` and start again.

Run: ``python studies/optimize_design.py [--out DIR] [--max-iter N] [--resume | --overwrite]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ambujax.analysis import optimize as O
from ambujax import design as D
from ambujax.report import optimize as report_optimize
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)

HERE = Path(__file__).resolve().parent


def run(out: Path, max_iter: int | None = None, resume: bool = False,
        config: Path = HERE / "design.toml", duration: float | None = None,
        overwrite: bool = False) -> dict:
    cfg = O.load_config(config)
    if duration is not None:
        cfg.setdefault("optimize", {})["duration"] = duration
    problem, settings, opts = O.problem_from_config(cfg)
    n = opts["max_iter"] if max_iter is None else max_iter
    names = [D.Scenario(**s).name for s in opts["scenarios"]]
    folder = Path(out) / "optimize"

    def progress(rec):
        if rec["iteration"] % 10 == 0 or not rec["accepted"]:
            state = (f"objective {rec['objective']:.4f}, worst constraint "
                     f"{rec['worst_constraint']:+.3f}" if rec["accepted"] else "rejected")
            print(f"  iteration {rec['iteration']:4d}: {state}", flush=True)

    result = O.optimize(problem, max_iter=n, settings=settings, out=folder, resume=resume,
                        overwrite=overwrite, checkpoint_every=opts["checkpoint_every"],
                        progress=progress,
                        config_meta={"config": cfg, "max_iter_requested": None})
    summary = report_optimize.write_results(problem, result, folder, names)
    # The report's section (run_all collects it).
    text = (folder / "optimized_design.md").read_text()
    (Path(out) / "optimize_design.md").write_text(text)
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
    print((args.out / "optimize_design.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
