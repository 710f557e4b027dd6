"""``ambujax sensitivity``: elasticities of comfort and of the motor limits (`ambujax.analysis.sensitivity`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ._common import add_design_option, check_out_folder, positive_float


def add_parser(sub) -> None:
    """Add ``ambujax sensitivity`` to the parser's subparsers."""
    p = sub.add_parser(
        "sensitivity",
        help="elasticities of comfort and the motor limits to every physical parameter and "
             "design variable")
    add_design_option(p)
    p.add_argument("--out", type=Path, default=Path("results/sensitivity"),
                   help="folder for sensitivity.md, .json, the tornado PNGs (and .html)")
    p.add_argument("--html", action="store_true", help="also write a self-contained HTML report")
    p.add_argument("--json", action="store_true",
                   help="print the top-K elasticities of every metric as JSON")
    p.add_argument("--duration", type=positive_float, default=6.0,
                   help="simulated time of every scenario (s)")
    p.add_argument("--dt", type=positive_float, default=1e-3,
                   help="controller sample interval (s)")
    p.add_argument("--top", type=int, default=5,
                   help="entries per metric in the tables and the printout; the top K are "
                        "checked by finite differences")
    p.add_argument("--scenario", action="append", default=None, metavar="ROAD@KMH[/LOAD]",
                   help="a scenario such as watt@20/table5 or iso8608:C@60 (repeat for several; "
                        "default: the optimizer's six, step and Watt hump at 20 km/h and ISO "
                        "8608 class C at 60 km/h, nominal and table5 load)")
    p.add_argument("--no-fd", action="store_true",
                   help="skip the finite-difference check (and the curvature)")
    p.set_defaults(handler=run)


def run(args) -> int:
    """Handler of ``ambujax sensitivity``: returns the exit code."""
    from .. import design as D
    from .. import io
    from ..analysis.sensitivity import (parse_scenario, problem_for_design, read_design_file,
                                        sensitivity)
    from ..report.sensitivity import summary_text, write_report

    if args.top < 1:
        raise ValueError(f"--top {args.top} must be at least 1.")
    check_out_folder(args.out)
    scenarios = (tuple(parse_scenario(t) for t in args.scenario) if args.scenario
                 else D.DEFAULT_SCENARIOS)
    controller, design = (read_design_file(args.design) if args.design is not None
                          else (None, None))
    problem, z = problem_for_design(design, scenarios, duration=args.duration, dt=args.dt,
                                    controller=controller)
    names = [s.name for s in scenarios]
    sens = sensitivity(problem, z, top=args.top, fd=not args.no_fd,
                       curvature=None if args.no_fd else "fd", scenario_names=names,
                       progress=lambda msg: print(f"  {msg}", file=sys.stderr, flush=True))
    sens.settings["design_file"] = None if args.design is None else str(args.design)
    written = write_report(sens, args.out, html_page=args.html, top=max(args.top, 10))
    if args.json:
        print(json.dumps(io.to_jsonable({
            "design_file": sens.settings["design_file"],
            "metrics": {k: {"value": m.value, "active_scenario": m.scenario,
                            "top": sens.ranked(k, args.top)}
                        for k, m in sens.metrics.items()},
            "curvature": sens.curvature,
            "written": [str(p) for p in written.values()]})))
    else:
        print("\n\n".join(summary_text(sens)))
        print(f"wrote {', '.join(str(p) for p in written.values())}")
    return 0
