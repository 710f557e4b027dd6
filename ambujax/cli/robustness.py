"""``ambujax robustness``: a design re-simulated where its assumptions fail
(`ambujax.analysis.robustness`)."""

from __future__ import annotations

import json
from pathlib import Path

from ._common import add_design_option, check_out_folder, jsonable, positive_float, timed_phase


def add_parser(sub) -> None:
    """Add ``ambujax robustness`` to the parser's subparsers."""
    p = sub.add_parser(
        "robustness",
        help="re-simulate a design with sensor noise and bias, compartment mass ±20 %% and "
             "Watt-hump speeds 10-40 km/h; every limit's margin in every case")
    add_design_option(p)
    p.add_argument("--out", type=Path, default=None,
                   help="folder to write robustness.md and robustness.json into (default: "
                        "print only)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--duration", type=positive_float, default=8.0, metavar="S",
                   help="simulated time of every ride (s), as in the design problem")
    p.add_argument("--dt", type=positive_float, default=1e-3, metavar="S",
                   help="controller sample interval (s)")
    p.set_defaults(handler=run)


def run(args) -> int:
    """Handler of ``ambujax robustness``: returns the exit code."""
    from .. import io
    from ..analysis import robustness as R
    from ..analysis.sensitivity import design_point, read_design_file

    check_out_folder(args.out)
    controller, design = (read_design_file(args.design) if args.design is not None
                          else (None, None))
    space, z = design_point(design, controller)
    params, ctrl = space.params(z), space.controller(z)
    with timed_phase("robustness", f"simulating {len(R.cases())} cases, {args.duration:g} s "
                                   "rides (one program, compiled first)..."):
        rows = R.robustness_check(params, ctrl, duration=args.duration, dt=args.dt)
    result = {"design_file": None if args.design is None else str(args.design),
              "controller": space.controller_name, "duration_s": args.duration, "dt_s": args.dt,
              "summary": R.summary(rows), "cases": rows}
    text = R.report_text(rows)
    if args.out is not None:
        io.atomic_write_text(Path(args.out) / "robustness.md", "# Robustness check\n\n"
                             + text + "\n")
        io.write_json(Path(args.out) / "robustness.json", result)
    if args.json:
        print(json.dumps(jsonable(result)))
    else:
        print(text)
    return 0
