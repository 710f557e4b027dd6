"""Benchmark: batched throughput — simulations per second for many distinct designs.

Each design has its own physical parameters (air-spring volume 0.6–1.6 x nominal, damping
5–2000 N s/m log-uniform, compartment mass 0.9–1.2 x nominal; the MRAC is designed on each
design's parameters), one 10 s ride at 1 kHz over the Watt hump at 20 km/h, reduced to its ride
metrics. Batches of 1, 64, 1024 and 8192 designs, float64 and float32, passive and MRAC.

Batches of up to ``--chunk`` designs (64) are one `jax.vmap`ped call; larger ones run as
size/chunk calls of the same compiled chunk program, one after the other (this bounds the memory
of the stored trajectories: a 10 s MRAC trajectory is about 8 MB per design in float64).
Compile time is reported separately; sizes of 1024 and more are timed once, smaller ones best
of ``--repeats``.

FLOPs per call come from XLA's cost analysis of the compiled program
(``compile().cost_analysis()['flops']``); that it is per call, loop trip count included, is
checked twice: a ride half as long costs about half (``flops_half_ride_over_full_*``, above 0.5
by the fixed per-design setup, mostly matrix exponentials) and the 64-design program costs 64
single designs (``flops_chunk_over_64x_single_*``). Achieved GFLOP/s are compared with the
machine's measured dgemm / sgemm GFLOP/s (a jitted 2048 x 2048 `jnp.dot`, same process): the
roofline fraction.

With ``--devices N`` each chunk is sharded over N devices (`jax.shard_map`; on a CPU, N virtual
devices, each running its share on a thread of its own: the script asks for them in
``XLA_FLAGS`` before JAX is imported).

Run: ``python benchmarks/bench_batch.py [--sizes 1 64 1024 8192] [--duration S] [--chunk C]
[--dtypes float64 float32] [--controllers passive mrac] [--devices N] [--layout vmap|map]
[--json FILE]``. ``--layout map`` runs each device's designs one after another (`jax.lax.map`),
each as a single ride's program, instead of one program vectorized over them.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def _devices_from_argv(argv):
    """The ``--devices N`` of the command line, read before JAX is imported: on a CPU, N virtual
    devices must be asked for in XLA_FLAGS before then."""
    for i, a in enumerate(argv):
        if a == "--devices" and i + 1 < len(argv):
            return int(argv[i + 1])
        if a.startswith("--devices="):
            return int(a.split("=", 1)[1])
    return 1


_N_DEVICES = _devices_from_argv(sys.argv[1:])
if _N_DEVICES > 1 and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS",
                                                                                   ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_force_host_platform_device_count={_N_DEVICES}").strip()

try:
    import ambujax  # noqa: F401
except ImportError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ambujax import bench as B
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)


def bench(sizes=(1, 64, 1024, 8192), dtypes=("float64", "float32"),
          controllers=("passive", "mrac"), duration=10.0, chunk=64, repeats=3, tiny=False,
          devices=1, layout="vmap"):
    """All figures as a dict (`tiny`: a smoke run, for tests)."""
    dt, gemm_n, flop_check = 1e-3, 2048, True
    if tiny:
        cfg = B.TINY
        sizes, duration, chunk, dt = tuple(cfg["batch_sizes"]), cfg["batch_duration"], \
            cfg["chunk"], cfg["dt"]
        repeats, gemm_n, dtypes, flop_check = 1, cfg["gemm_n"], ("float64",), False
    out = B.batch(sizes, dtypes, controllers, duration, dt, chunk=chunk, repeats=repeats,
                  gemm_n=gemm_n, flop_check=flop_check, devices=devices, layout=layout)
    out["machine"] = B.machine()
    out["versions"] = B.versions()
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 8192])
    ap.add_argument("--dtypes", nargs="+", default=["float64", "float32"])
    ap.add_argument("--controllers", nargs="+", default=["passive", "mrac"])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--chunk", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--devices", type=int, default=1,
                    help="shard each chunk over this many devices (on a CPU: virtual devices, "
                         "one thread each; asked for in XLA_FLAGS by this script)")
    ap.add_argument("--layout", choices=("vmap", "map"), default="vmap",
                    help="each device's designs vectorized (vmap) or one after another "
                         "(jax.lax.map)")
    ap.add_argument("--tiny", action="store_true", help="smoke run (tests)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    res = bench(tuple(args.sizes), tuple(args.dtypes), tuple(args.controllers), args.duration,
                args.chunk, args.repeats, args.tiny, args.devices, args.layout)
    return B.report(res, args.json)


if __name__ == "__main__":
    main()
