"""``ambujax optimize``: the design problem of a design file, resumable (`ambujax.analysis.optimize`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ._common import check_out_folder, jsonable


def add_parser(sub) -> None:
    """Add this subcommand to the ``ambujax`` parser's subparsers."""
    opt = sub.add_parser("optimize", help="tune the AVI hardware and a controller together (any "
                                          "registered one; the MRAC by default)")
    opt.add_argument("--config", type=Path, default=None,
                     help="design TOML file (default: the built-in scenario set and variables)")
    again = opt.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue the run in --out from its last good checkpoint")
    again.add_argument("--overwrite", action="store_true",
                       help="start a new run in --out even if it holds one: the earlier run's "
                            "files are moved into OUT/previous-<UTC time>/ (nothing is deleted)")
    opt.add_argument("--max-iter", type=int, default=None, help="total iterations")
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


class _Progress:
    """A one-line progress bar on a terminal, a line every 10 iterations otherwise."""

    def __init__(self, total, stream):
        self.total, self.stream = total, stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()

    def __call__(self, rec):
        i = rec["iteration"] + 1
        if rec.get("accepted"):
            text = (f"iter {i:4d}/{self.total}  objective {rec['objective']:.4f}  "
                    f"worst margin {-100 * rec['worst_constraint']:+.1f} % (1 - value/limit)")
        else:
            text = f"iter {i:4d}/{self.total}  trial step rejected (step x{rec['step_scale']:g})"
        width = 20
        bar = "#" * int(width * i / max(self.total, 1))
        line = f"[{bar:<{width}}] {text}"
        if self.tty:
            print("\r" + line, end="" if i < self.total else "\n", file=self.stream, flush=True)
        elif i % 10 == 0 or i == self.total or not rec.get("accepted"):
            print(line, file=self.stream, flush=True)


def _robustness(problem, z):
    """The robustness check of design `z` of `problem` (its rides' duration and dt)."""
    from ..analysis import robustness as R

    print(f"  robustness check of the optimized design ({len(R.cases())} rides)...",
          file=sys.stderr, flush=True)
    return R.check_design(problem, z)


def run(args) -> int:
    from ..analysis import optimize as O
    from .. import design as D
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
    max_iter = args.max_iter if args.max_iter is not None else O.max_iter_of(cfg)
    problem, result, run = O.optimize_config(cfg, max_iter=max_iter, out=args.out,
                                             resume=args.resume, overwrite=args.overwrite,
                                             progress=_Progress(max_iter, sys.stderr))
    names = run["names"]
    rows = None if args.no_robustness else _robustness(problem, result.state.z)
    summary = report_optimize.write_results(problem, result, args.out, names, robustness=rows)
    if args.json:
        print(json.dumps(jsonable(summary)))
    else:
        print((Path(args.out) / "optimized_design.md").read_text())
        print(f"wrote {Path(args.out) / 'design.toml'}, design.json, convergence.png, "
              "optimized_design.md, log.jsonl")
    return 0
