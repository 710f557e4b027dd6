"""Benchmark: what a first `simulate` call costs from a fresh process, step by step.

Prints the seconds of: importing ambujax; `params.validate` (its compiled check); the dt rule's
`validation.max_dt`; and the first `simulate` call (compile + run) of a 10 s passive Watt-hump
ride. With ``--no-checks`` the rules evaluated *inside* the compiled program
(`params.is_valid`, `validation.fastest_frequency`) are replaced by constants, which shows what
they add to the compilation. Run each variant in its own process, alternating, e.g.:

    for m in "" --no-checks "" --no-checks; do python benchmarks/bench_cold_start.py $m; done
"""

import argparse
import time

t0 = time.perf_counter()
import jax.numpy as jnp  # noqa: E402

import ambujax as aj  # noqa: E402
from ambujax import params as P  # noqa: E402
from ambujax import validation as V  # noqa: E402
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-checks", action="store_true")
    args = ap.parse_args(argv)
    if args.no_checks:
        P.is_valid = lambda p: jnp.asarray(True)
        V.fastest_frequency = lambda p, config="isolated": jnp.asarray(1.0)
    t1 = time.perf_counter()
    P.validate(aj.Params())
    t2 = time.perf_counter()
    V.max_dt(aj.Params(), "isolated")
    t3 = time.perf_counter()
    traj = aj.simulate(aj.Params(), aj.WattHump(), aj.Passive(), duration=10.0)
    traj.x.block_until_ready()
    t4 = time.perf_counter()
    print(f"{'no checks' if args.no_checks else 'checks'}: import {t1 - t0:.2f} s, validate "
          f"{t2 - t1:.2f} s, max_dt {t3 - t2:.2f} s, first simulate {t4 - t3:.2f} s")


if __name__ == "__main__":
    main()
