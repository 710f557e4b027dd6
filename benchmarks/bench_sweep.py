"""Benchmark: sweep throughput (designs per second) on one device and sharded over four.

A fixed sweep: 64 designs (an 8 x 8 grid of the air-spring volume V0, 2–30 L, and the AVI
damping C_a, 1–5000 N s/m), each a 10 s Watt-hump ride at 20 km/h and 1 kHz under the paper's
MRAC (re-designed for each point), evaluated by `ambujax.analysis.sweep.sweep` in one chunk of 64.

Measured side by side:

* **1 device** — this process (``jax.devices()`` must be a single device), the 64 points in one
  vmapped call, and again one point at a time (``micro_batch=1``, `jax.lax.map`);
* **4 devices** — a subprocess with ``XLA_FLAGS=--xla_force_host_platform_device_count=4``
  (four virtual CPU devices; the chunk is sharded 16 points per device over a 1-D mesh). On the
  CPU with several devices `ambujax.analysis.sweep` evaluates each device's points one at a time (a
  jaxlib 0.10 batched-LAPACK deadlock, see `ambujax.analysis.sweep.sweep`), so the fair single-device
  baseline for the sharding itself is the one-at-a-time row.

For each: the first sweep (compilation included), the steady sweep (best of N after
compilation; host-side point table and value checks included), designs per second, the number of
traces of the chunk function, and the largest relative difference of a_w against the
one-device run.
On a CPU the four "devices" share the machine's cores, so the ratio says how well XLA's CPU
backend uses them when given four independent programs, not what four accelerators would give.

Run: ``python benchmarks/bench_sweep.py [--repeats N] [--duration S] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)

ROOT = Path(__file__).resolve().parent.parent


def _sweep_args(duration):
    from ambujax.analysis import sweep as SW

    case = SW.Case(road="watt", speed=20.0 / 3.6, controller="mrac", duration=duration, dt=1e-3)
    axes = {"air_spring.volume": np.geomspace(0.002, 0.030, 8),
            "air_spring.damping": np.geomspace(1.0, 5000.0, 8)}
    return case, axes


def worker(duration=10.0, repeats=3, micro_batch=None) -> dict:
    """Time the fixed sweep on all of this process's devices."""
    import jax

    from ambujax.analysis import sweep as SW

    case, axes = _sweep_args(duration)
    before = SW.chunk_traces()
    t0 = time.perf_counter()
    ds = SW.sweep(case, axes, chunk_size=64, progress=False, micro_batch=micro_batch)
    first = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        SW.sweep(case, axes, chunk_size=64, progress=False, micro_batch=micro_batch)
        best = min(best, time.perf_counter() - t0)
    per_device = 64 // len(jax.devices())
    micro = int(ds.attrs["micro_batch"]) or per_device
    return {"devices": len(jax.devices()), "points": int(ds.attrs["n_points"]),
            "evaluation": (f"vmap over {per_device}" if micro == per_device
                           else f"{per_device} one at a time" if micro == 1
                           else f"{per_device} in vmaps of {micro}"),
            "first_s": first, "steady_s": best, "points_per_s": ds.attrs["n_points"] / best,
            "traces": SW.chunk_traces() - before, "n_failed": int(ds.attrs["n_failed"]),
            "a_w": ds["a_w"].values.ravel().tolist()}


def bench(duration=10.0, repeats=3) -> dict:
    import jax

    if len(jax.devices()) != 1:
        raise SystemExit("run the benchmark without XLA_FLAGS device-count overrides: the "
                         "one-device figure needs a single device.")
    one = worker(duration, repeats)
    seq = worker(duration, repeats, micro_batch=1)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, __file__, "--worker", "--duration", str(duration),
                           "--repeats", str(repeats)], env=env, capture_output=True, text=True,
                          check=False)
    if proc.returncode != 0:
        raise SystemExit(f"the 4-device worker failed:\n{proc.stderr[-3000:]}")
    four = json.loads(proc.stdout.strip().splitlines()[-1])
    ref = np.asarray(one["a_w"])
    diff = float(np.max(np.abs(np.asarray(four["a_w"]) - ref) / np.abs(ref)))
    return {"duration_s": duration, "one": one, "one_sequential": seq, "four": four,
            "max_rel_diff_a_w": diff, "speedup": one["steady_s"] / four["steady_s"],
            "speedup_vs_sequential": seq["steady_s"] / four["steady_s"],
            "platform": platform.platform(), "cpu_count": os.cpu_count(),
            "jax": jax.__version__}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="ride length (s)")
    ap.add_argument("--repeats", type=int, default=3, help="steady sweeps (best is reported)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.duration, args.repeats)))
        return 0
    res = bench(args.duration, args.repeats)
    print(f"sweep of {res['one']['points']} designs, {args.duration:g} s Watt hump at 20 km/h, "
          f"1 kHz, MRAC; {res['cpu_count']} CPU cores, jax {res['jax']}")
    print("| devices | points per device | first sweep (compile + run) | steady sweep | "
          "designs/s | traces |")
    print("|---:|---|---:|---:|---:|---:|")
    for r in (res["one"], res["one_sequential"], res["four"]):
        print(f"| {r['devices']} | {r['evaluation']} | {r['first_s']:.2f} s | "
              f"{r['steady_s']:.3f} s | {r['points_per_s']:.1f} | {r['traces']} |")
    print(f"throughput, 4 devices / 1 device: {res['speedup']:.2f}x (vmap on 1 device), "
          f"{res['speedup_vs_sequential']:.2f}x (one at a time on 1 device); largest relative "
          f"a_w difference, 4 devices vs 1: {res['max_rel_diff_a_w']:.1e}")
    if args.json is not None:
        from ambujax import io

        io.write_json(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
