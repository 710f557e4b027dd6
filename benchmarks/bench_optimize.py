"""Benchmark: end to end — the default robust design optimization.

``ambujax.analysis.optimize.optimize(make_problem(), max_iter=N)``: the default scenario set (step and Watt
hump at 20 km/h, ISO 8608 class C at 60 km/h, nominal and Table 5 loads, 8 s at 1 kHz), the
default design space and `ALSettings` (as ``studies/design.toml``, which runs 150 iterations).
Reported: problem set-up time (the non-isolated reference rides), total wall time, compile time
(the first gradient evaluation), the first and second iterations, the steady s/iteration (median
after the second), the final check, and the simulator traces (`ambujax.simulation.traces()`)
after the first iteration — each one a recompilation; there must be none.

Run: ``python benchmarks/bench_optimize.py [--max-iter N] [--method lbfgs|adam] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

try:
    import ambujax  # noqa: F401
except ImportError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ambujax import bench as B
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)


def bench(max_iter=150, duration=8.0, method=None, tiny=False):
    """All figures as a dict (`tiny`: a few iterations of a one-scenario 1 s problem, tests)."""
    dt, scenarios = 1e-3, None
    if tiny:
        cfg = B.TINY
        max_iter, duration, dt = cfg["opt_iter"], cfg["grad_duration"], cfg["dt"]
        scenarios, method = B._quick_scenarios(cfg), cfg["method"]
    out = B.optimization(max_iter, duration, dt, scenarios, method=method)
    out["machine"] = B.machine()
    out["versions"] = B.versions()
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-iter", type=int, default=150)
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--method", choices=("lbfgs", "adam"), default=None,
                    help="inner minimizer (default: ALSettings' default)")
    ap.add_argument("--tiny", action="store_true", help="smoke run (tests)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    res = bench(args.max_iter, args.duration, args.method, args.tiny)
    return B.report(res, args.json)


if __name__ == "__main__":
    main()
