"""``ambujax bench``: the quick benchmark table (`ambujax.bench`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def add_parser(sub) -> None:
    """Add ``ambujax bench`` to the parser's subparsers."""
    p = sub.add_parser(
        "bench", help="quick benchmark of ambujax: rides, batches, the design gradient "
                      "against finite differences, the optimizer; prints one table of figures "
                      "and targets (the scipy / python-control ride baselines: python "
                      "benchmarks/bench_quick.py)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--out", type=Path, default=None,
                   help="folder to write bench.json and bench.md into (atomically)")
    p.add_argument("--tiny", action="store_true",
                   help="a seconds-long smoke run (for tests; the figures mean nothing)")
    p.set_defaults(handler=run)


def run(args) -> int:
    """Handler of ``ambujax bench``: returns the exit code."""
    from .. import io
    from ..bench import quick, table

    log = None if args.json else (lambda m: print(f"... {m}", file=sys.stderr, flush=True))
    res = quick(tiny=args.tiny, log=log)
    if args.out is not None:
        io.write_json(Path(args.out) / "bench.json", res)
        io.atomic_write_text(Path(args.out) / "bench.md", table(res) + "\n")
    if args.json:
        print(json.dumps(io.to_jsonable(res)))
    else:
        print(table(res))
    return 0
