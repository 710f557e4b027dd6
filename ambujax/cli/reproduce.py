"""``ambujax reproduce``: the paper-reproduction study (`ambujax.analysis.reproduce`)."""

from __future__ import annotations

import json
from pathlib import Path

from ._common import check_out_folder, positive_float, slow_phase, status


def add_parser(sub) -> None:
    """Add this subcommand to the ``ambujax`` parser's subparsers."""
    rep = sub.add_parser("reproduce", help="run the paper-reproduction study")
    rep.add_argument("--json", action="store_true", help="print the result as JSON")
    rep.add_argument("--out", type=Path, default=None,
                     help="folder for tables and figures (default: print only)")
    rep.add_argument("--duration", type=positive_float, default=10.0, metavar="S",
                     help="simulated time of every ride (s)")
    rep.set_defaults(handler=run)


def run(args) -> int:
    """Handler of ``ambujax reproduce``: returns the exit code. A status line on stderr per
    controller and road (and per load-change ride) as the study runs."""
    from ..analysis import reproduce as R

    check_out_folder(args.out)
    status("reproduce", f"{' and '.join(R.ROADS)} at {R.SPEED_KMH:g} km/h, "
                        f"{args.duration:g} s rides: each controller on each road (both loads "
                        "in one call), then the load change; each program compiles on its "
                        "first call...")
    result = R.run(args.duration, progress=lambda message: status("reproduce", "  " + message))
    if args.out is not None:
        with slow_phase("reproduce", f"writing the tables and figures into {args.out}..."):
            R.write_results(result, args.out)
    if args.json:
        print(json.dumps(R.summary(result)))
    else:
        print(R.markdown(result))
    return 0
