"""``ambujax bench``: the quick benchmark table (`ambujax.bench`)."""

from __future__ import annotations

import json
from pathlib import Path

from ._common import check_out_folder, status


def add_parser(sub) -> None:
    """Add ``ambujax bench`` to the parser's subparsers."""
    p = sub.add_parser(
        "bench", help="quick benchmark of ambujax: rides, batches, the design gradient "
                      "against finite differences, the optimizer; prints one table of figures "
                      "and targets (2-3 min on a 2-core machine, measured 2026-12-20; "
                      "--tiny: 11-15 s; the scipy / python-control ride baselines: python "
                      "benchmarks/bench_quick.py)",
        description="Time ambujax's rides, batches of 1024 designs, the design objective's "
                    "gradient against finite differences and a few optimizer iterations of "
                    "the default problem, and print one table of figures and targets. Most of "
                    "the time is XLA compiling its programs: 2-3 min on a 2-core machine "
                    "(131 s and 187 s, measured 2026-12-20 by benchmarks/timings.py and by "
                    "hand; 14 min while other jobs kept its load average near 8). A status "
                    "line on stderr before every step.")
    p.add_argument("--json", action="store_true",
                   help="print the result as one JSON object (the only thing on stdout; the "
                        "status lines stay on stderr)")
    p.add_argument("--out", type=Path, default=None,
                   help="folder to write bench.json and bench.md into, atomically (default: "
                        "print only)")
    p.add_argument("--tiny", action="store_true",
                   help="a smoke run of the rides and the batch alone (one 0.2 s skyhook ride "
                        "and a batch of 8, at 500 Hz; no design problem): two compiled "
                        "programs, 11-15 s on a 2-core machine (11 s and 14.8 s, measured "
                        "2026-12-20; 2.5 min under a load average near 8); the figures mean "
                        "nothing")
    p.set_defaults(handler=run)


def run(args) -> int:
    """Handler of ``ambujax bench``: returns the exit code. Status lines on stderr."""
    from .. import io
    from ..bench import quick, table

    check_out_folder(args.out)
    res = quick(tiny=args.tiny, log=lambda message: status("bench", message))
    if args.out is not None:
        io.write_json(Path(args.out) / "bench.json", res)
        io.atomic_write_text(Path(args.out) / "bench.md", table(res) + "\n")
    if args.json:
        print(json.dumps(io.to_jsonable(res)))
    else:
        print(table(res))
    return 0
