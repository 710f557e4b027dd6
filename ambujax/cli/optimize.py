"""``ambujax optimize``: the design problem of a design file, resumable
(`ambujax.analysis.optimize`); status lines and the iterations' progress on stderr."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ._common import Progress, check_out_folder, jsonable, shown, slow_phase, status
from ._common import timed_phase


def add_parser(sub) -> None:
    """Add this subcommand to the ``ambujax`` parser's subparsers."""
    opt = sub.add_parser("optimize", help="tune the AVI hardware and a controller together (any "
                                          "registered one; the MRAC by default)")
    opt.add_argument("--config", type=Path, default=None, metavar="FILE",
                     help="design TOML file (default: the built-in scenario set and variables)")
    again = opt.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue the run in --out from its last good checkpoint")
    again.add_argument("--overwrite", action="store_true",
                       help="start a new run in --out even if it holds one: the earlier run's "
                            "files are moved into OUT/previous-<UTC time>/ (nothing is deleted)")
    opt.add_argument("--max-iter", type=int, default=None, metavar="N",
                     help="total iterations, those of a resumed run's earlier segments included "
                          "(default: the design file's [optimize] max_iter; 60 without one)")
    opt.add_argument("--start", type=Path, action="append", default=None, metavar="DESIGN",
                     help="a design file (design.toml or design.json of an earlier run) to "
                          "screen as a start with the initial design and the design file's "
                          "[optimize] start; repeatable")
    opt.add_argument("--no-robustness", action="store_true",
                     help="skip the robustness check of the optimized design (sensor noise and "
                          "bias, compartment mass ±20 %%, Watt-hump speeds 10-40 km/h; see "
                          "'ambujax robustness')")
    opt.add_argument("--json", action="store_true", help="print the result as JSON")
    opt.add_argument("--out", type=Path, default=Path("results/optimize"),
                     help="folder for the run (manifest, log, checkpoints, design and figures); "
                          "a folder that holds a run needs --resume or --overwrite")
    opt.set_defaults(handler=run)


def _iteration_text(rec) -> str:
    """One iteration's progress text: the objective and the worst margin 1 − value / limit in %
    (positive inside every limit: the record's ``worst_margin``, or minus the
    ``worst_constraint``, value / limit − 1, of logs written before it), or the rejected trial
    step."""
    from ..report import fmt

    if rec.get("accepted"):
        margin = rec["worst_margin"] if "worst_margin" in rec else -rec["worst_constraint"]
        return (f"objective {shown(rec['objective'])[0]}  worst {fmt.MARGIN_ASCII} "
                f"{fmt.margin_pct(margin)}")
    return f"trial step rejected (step x{shown(rec['step_scale'])[0]})"


class _Progress:
    """The iterations' progress on stderr (`ambujax.cli._common.Progress`: a tqdm bar on a
    terminal, else a plain line at the first iteration, every `every` iterations (default: a
    tenth of the run, at most 10), at every rejected step and at the last); called with each
    iteration's log record."""

    def __init__(self, total, stream=None, every=None, tty=None):
        self.bar = Progress(total, "optimize", stream=stream, unit="iter", every=every, tty=tty)

    def __call__(self, rec):
        self.bar.update(rec["iteration"] + 1, _iteration_text(rec),
                        notable=not rec.get("accepted"))

    def close(self, summary=None):
        self.bar.close(summary)


def _robustness(problem, z):
    """The robustness check of design `z` of `problem` (its rides' duration and dt)."""
    from ..analysis import robustness as R

    with timed_phase("optimize", f"robustness check of the optimized design ({len(R.cases())} "
                                 "rides, one compiled program)..."):
        return R.check_design(problem, z)


def run(args) -> int:
    from ..analysis import optimize as O
    from .. import design as D
    from ..io import recorder
    from ..report import optimize as report_optimize

    if args.max_iter is not None and args.max_iter < 0:
        raise ValueError(f"--max-iter {args.max_iter} must be >= 0 (the total number of "
                         "iterations).")
    check_out_folder(args.out)
    cfg = O.load_config(args.config) if args.config is not None else {}
    if args.start:
        for path in args.start:
            if not path.is_file():
                raise ValueError(f"--start {path}: no such file.")
        opt = cfg.setdefault("optimize", {})
        opt["start"] = list(opt.get("start", [])) + [str(p.resolve()) for p in args.start]
    # The folder rules first, so that a refusal does not wait for the problem to compile.
    O.check_out_folder(args.out, O.settings_from_config(cfg), {"config": cfg},
                       resume=args.resume, overwrite=args.overwrite)
    # One writer per run folder, from here to the report: a second run into it is refused now.
    with recorder.run_lock(args.out):
        return _run(args, O, D, report_optimize, cfg)


def _run(args, O, D, report_optimize, cfg) -> int:
    """The rest of `run`, with the run folder locked."""
    max_iter = args.max_iter if args.max_iter is not None else O.max_iter_of(cfg)
    progress = _Progress(max_iter, sys.stderr)
    try:
        problem, result, run = O.optimize_config(
            cfg, max_iter=max_iter, out=args.out, resume=args.resume, overwrite=args.overwrite,
            progress=progress, status=lambda message: status("optimize", message))
    finally:
        progress.close()
    stop = {"max_iter": "the iteration budget reached", "converged": "converged"}
    status("optimize", f"{len(result.history)} iterations in {shown(result.wall_time_s)[0]} s; "
                       f"stopped: {stop.get(result.final['stop'], result.final['stop'])}")
    names = run["names"]
    rows = None if args.no_robustness else _robustness(problem, result.state.z)
    with slow_phase("optimize", "writing the results (tables, convergence figure)..."):
        summary = report_optimize.write_results(problem, result, args.out, names,
                                                robustness=rows)
    if args.json:
        print(json.dumps(jsonable(summary)))
    else:
        print((Path(args.out) / "optimized_design.md").read_text())
        print(f"wrote {Path(args.out) / 'design.toml'}, design.json, convergence.png, "
              "optimized_design.md, log.jsonl")
    return 0
