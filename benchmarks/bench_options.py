"""Benchmark: ambujax's XLA compiler options (`ambujax._xla.COMPILER_OPTIONS`) on and off.

The same lowered programs compiled twice in one process, with ambujax's options and with XLA's
defaults, then timed in alternation: one 10 s ride of the passive, SOF and MRAC controllers (its
metrics alone), the bare loop's floor (`ambujax.bench.floor`'s one-product form), and the default
design objective's gradient (compile time of XLA alone, the trace being shared). Reported: each
program's run time with the options over without, both compile times, and the largest relative
difference of their results (the options must change speed, not answers). Worth rerunning when
jaxlib changes: the options' benefit belongs to a version of XLA.

Run: ``python benchmarks/bench_options.py [--rounds R] [--duration S] [--json FILE]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

try:
    import ambujax  # noqa: F401
except ImportError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ambujax import bench as B  # noqa: E402
from ambujax import use_float64  # noqa: E402

use_float64()


def _rel(a, b):
    import jax

    worst = 0.0
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        x, y = np.asarray(x, float), np.asarray(y, float)
        scale = max(float(np.max(np.abs(y))), 1e-300) if y.size else 1.0
        worst = max(worst, float(np.max(np.abs(x - y))) / scale if y.size else 0.0)
    return worst


def bench(rounds=7, duration=10.0, tiny=False):
    import inspect

    import jax
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree

    from ambujax import _xla
    from ambujax import params as P
    from ambujax import simulation as S

    dt = 1e-3
    if tiny:
        duration, rounds = 0.2, 1
    opts = _xla.compiler_options()
    params, road, speed = P.Params(), B._bench_road(duration), jnp.asarray(20 * B.KMH)
    lowered = {}
    for kind in ("passive", "sof", "mrac"):
        ctl = B._controller(kind, params)
        fn = jax.jit(lambda p, c, s: S.ride_metrics(S.simulate(p, road, c, speed=s,
                                                               duration=duration, dt=dt)))
        lowered[f"{kind}_ride_metrics"] = (fn.lower(params, ctl, speed), (params, ctl, speed))
    stages, _ = B._floor_stages(duration, dt, "float64")
    floor_run = stages["floor_one_product_run_s"]
    f_args = floor_run.args
    unroll = inspect.signature(S.simulate).parameters["unroll"].default
    floor_fn = B._floor_program(int(unroll), True).__wrapped__
    lowered["floor"] = (jax.jit(floor_fn).lower(*f_args), f_args)
    if not tiny:
        prob = B._problem(8.0, dt, B._scenarios(None), False)
        v0, unravel = ravel_pytree(prob.space.initial())
        grad = jax.jit(jax.grad(lambda x: prob.evaluate(unravel(x))[0]))
        lowered["objective_gradient"] = (grad.lower(v0), (v0,))
    res = {"options": {k: str(v) for k, v in opts.items()}, "rounds": rounds}
    progs = {}
    for name, (low, args) in lowered.items():
        for tag, o in (("with", opts), ("without", {})):
            t0 = time.perf_counter()
            c = low.compile(compiler_options=o) if o else low.compile()
            res[f"{name}_compile_{tag}_options_s"] = time.perf_counter() - t0
            progs[(name, tag)] = (c, args)
    best = {k: np.inf for k in progs}
    for _ in range(max(1, int(rounds))):
        for k, (c, args) in progs.items():
            # Two calls in a row, the better kept: the first runs on the previous program's caches.
            best[k] = min(best[k], B._best(lambda c=c, args=args: c(*args), 2))
    for name, (_, args) in lowered.items():
        res[f"{name}_with_options_s"] = best[(name, "with")]
        res[f"{name}_without_options_s"] = best[(name, "without")]
        res[f"{name}_run_with_over_without"] = best[(name, "with")] / best[(name, "without")]
        res[f"{name}_max_rel_diff"] = _rel(progs[(name, "with")][0](*args),
                                           progs[(name, "without")][0](*args))
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--tiny", action="store_true", help="smoke run (tests)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    res = bench(args.rounds, args.duration, args.tiny)
    res["machine"] = B.machine()
    return B.report(res, args.json)


if __name__ == "__main__":
    main()
