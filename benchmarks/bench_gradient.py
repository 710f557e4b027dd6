"""Benchmark: the design objective's gradient against one forward evaluation and against central
finite differences, and its memory.

Measured in one process (implementation: `ambujax.bench.gradient`):

* forward time of the full design objective (the default 6 scenarios, 8 s each, one vmapped
  simulation) and the time of its reverse-mode gradient with respect to every design scalar
  (both after compilation) — the ratio is what exact gradients cost;
* a central finite-difference gradient (2n forward evaluations, n the number of design scalars:
  what Simulink Design Optimization does), **measured**: ``--fd-pairs k`` of the n pairs are
  timed (evenly spread over the design vector; all by default) and the time scaled by n/k; the
  FD and reverse-mode gradients are compared on those k components;
* peak memory of the gradient over a 20 s horizon at 1 kHz (one scenario), with and without
  rematerialization (`remat=True`, `jax.checkpoint` on the scan body), from XLA's compiled
  memory analysis.

Run: ``python benchmarks/bench_gradient.py [--duration S] [--repeats N] [--fd-pairs K]
[--json FILE]``.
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


def bench(duration=8.0, repeats=3, memory_duration=20.0, fd_pairs=None, tiny=False):
    """All figures as a dict (`tiny`: a smoke run on one short scenario, for tests)."""
    scenarios, dt, remat = None, 1e-3, (False, True)
    if tiny:
        cfg = B.TINY
        duration, repeats, fd_pairs = cfg["grad_duration"], 1, cfg["fd_pairs"]
        memory_duration, dt = cfg["memory_duration"], cfg["dt"]
        scenarios, remat = B._quick_scenarios(cfg), (False,)
    out = B.gradient(duration, dt, repeats, fd_pairs, scenarios=scenarios,
                     memory_duration=memory_duration, memory_remat=remat)
    out["machine"] = B.machine()
    out["versions"] = B.versions()
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--fd-pairs", type=int, default=None,
                    help="central-difference pairs to time (default: all n)")
    ap.add_argument("--memory-duration", type=float, default=20.0)
    ap.add_argument("--tiny", action="store_true", help="smoke run (tests)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    res = bench(args.duration, args.repeats, args.memory_duration, args.fd_pairs, args.tiny)
    return B.report(res, args.json)


if __name__ == "__main__":
    main()
