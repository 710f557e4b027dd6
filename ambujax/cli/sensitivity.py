"""``ambujax sensitivity``: elasticities of comfort and of the motor limits
(`ambujax.analysis.sensitivity`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..analysis.sensitivity import SETTINGS
from ._common import add_design_option, check_out_folder, positive_float


def add_parser(sub) -> None:
    """Add ``ambujax sensitivity`` to the parser's subparsers; its defaults are the report's
    settings, `ambujax.analysis.sensitivity.SETTINGS` (those of `studies/sensitivity_report.py`
    too)."""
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
    p.add_argument("--duration", type=positive_float, default=SETTINGS.duration,
                   help=f"simulated time of every scenario (s; default {SETTINGS.duration:g})")
    p.add_argument("--dt", type=positive_float, default=SETTINGS.dt,
                   help=f"controller sample interval (s; default {SETTINGS.dt:g})")
    p.add_argument("--top", type=int, default=SETTINGS.top,
                   help=f"rows per ranked table and entries of the printout (default "
                        f"{SETTINGS.top})")
    p.add_argument("--fd-top", type=int, default=SETTINGS.fd_top,
                   help=f"top entries of {', '.join(SETTINGS.fd_metrics)} checked by finite "
                        f"differences (default {SETTINGS.fd_top})")
    p.add_argument("--scenario", action="append", default=None, metavar="ROAD@KMH[/LOAD]",
                   help="a scenario such as watt@20/table5 or iso8608:C@60 (repeat for several; "
                        "default: "
                        f"{', '.join(s.name for s in SETTINGS.scenarios)})")
    p.add_argument("--no-fd", action="store_true",
                   help="skip the finite-difference check (and the curvature)")
    p.set_defaults(handler=run)


def run(args) -> int:
    """Handler of ``ambujax sensitivity``: returns the exit code."""
    from .. import io
    from ..analysis.sensitivity import (MARGIN_UNIT, parse_scenario, problem_for_design,
                                        read_design_file, sensitivity)
    from ..report.sensitivity import settings_text, summary_text, write_report

    for flag, value in (("--top", args.top), ("--fd-top", args.fd_top)):
        if value < 1:
            raise ValueError(f"{flag} {value} must be at least 1.")
    check_out_folder(args.out)
    scenarios = (tuple(parse_scenario(t) for t in args.scenario) if args.scenario
                 else SETTINGS.scenarios)
    controller, design = (read_design_file(args.design) if args.design is not None
                          else (None, None))
    problem, z = problem_for_design(design, scenarios, duration=args.duration, dt=args.dt,
                                    controller=controller)
    names = [s.name for s in scenarios]
    sens = sensitivity(problem, z, top=args.fd_top, fd=not args.no_fd,
                       fd_metrics=SETTINGS.fd_metrics, fd_step=SETTINGS.fd_step,
                       curvature=None if args.no_fd else SETTINGS.curvature,
                       scenario_names=names,
                       progress=lambda msg: print(f"  {msg}", file=sys.stderr, flush=True))
    sens.settings["design_file"] = None if args.design is None else str(args.design)
    written = write_report(sens, args.out, html_page=args.html, top=args.top)
    if args.json:
        print(json.dumps(io.to_jsonable({
            "design_file": sens.settings["design_file"],
            "settings": settings_text(sens, args.top),
            "metrics": {k: {"value": m.value, "active_scenario": m.scenario,
                            **({"margin": m.margin, "margin_unit": MARGIN_UNIT}
                               if m.margin is not None else {}),
                            "top": sens.ranked(k, args.top)}
                        for k, m in sens.metrics.items()},
            "curvature": sens.curvature,
            "written": [str(p) for p in written.values()]})))
    else:
        print(f"Settings: {settings_text(sens, args.top)}")
        print("\n\n".join(summary_text(sens)))
        print(f"wrote {', '.join(str(p) for p in written.values())}")
    return 0
