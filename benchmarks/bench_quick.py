"""Benchmark: the table of ``ambujax bench`` with the rides' baselines filled in.

``ambujax bench`` times ambujax alone; this script runs the same `ambujax.bench.quick` with
`baselines.compare_forward` (the MRAC and passive rides against the numpy / scipy RK45 /
python-control versions of the same loop, in one process) and prints the table, so its first
rows carry the ratios against scipy RK45 and python-control.

Run: ``python benchmarks/bench_quick.py [--tiny] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

try:
    import ambujax  # noqa: F401
except ImportError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from ambujax import bench as B  # noqa: E402
import baselines  # noqa: E402
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)


def bench(tiny=False, log=None):
    """The `ambujax.bench.quick` result with the rides' baselines (`tiny`: a smoke run)."""
    return B.quick(tiny=tiny, log=log, compare=baselines.compare_forward)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="smoke run (tests; figures meaningless)")
    ap.add_argument("--json", default=None, help="also write the result to this JSON file")
    args = ap.parse_args(argv)
    res = bench(args.tiny, log=lambda m: print(f"... {m}", file=sys.stderr, flush=True))
    if args.json:
        from ambujax import io

        io.write_json(args.json, res)
    print(B.table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
