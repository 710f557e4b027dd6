"""``ambujax reproduce``: the paper-reproduction study (`ambujax.analysis.reproduce`)."""

from __future__ import annotations

import json
from pathlib import Path

from ._common import check_out_folder, positive_float


def add_parser(sub) -> None:
    """Add this subcommand to the ``ambujax`` parser's subparsers."""
    rep = sub.add_parser("reproduce", help="run the paper-reproduction study")
    rep.add_argument("--json", action="store_true", help="print the result as JSON")
    rep.add_argument("--out", type=Path, default=None, help="folder for tables and figures")
    rep.add_argument("--duration", type=positive_float, default=10.0, help="simulated time (s)")
    rep.set_defaults(handler=run)


def run(args) -> int:
    from ..analysis import reproduce as R

    check_out_folder(args.out)
    if args.out is not None:
        result = R.run(args.duration)
        R.write_results(result, args.out)
    else:
        result = R.run(args.duration)
    if args.json:
        print(json.dumps(R.summary(result)))
    else:
        print(R.markdown(result))
    return 0
