"""Benchmark: the design objective's gradient against one forward evaluation, and its memory.

Measured in one process:

* forward time of the full design objective (all scenarios in one vmapped simulation) and the
  time of its reverse-mode gradient with respect to every design variable (both after
  compilation) — the ratio is what exact gradients cost;
* a central finite-difference gradient (2n forward evaluations, n the number of scalar design
  variables: what Simulink Design Optimization does), estimated as 2n forward times;
* peak temporary memory of the gradient over a 20 s horizon at 1 kHz (one scenario), with and
  without rematerialization (`remat=True`, `jax.checkpoint` on the scan body), read from XLA's
  compiled memory analysis.

Run: ``python benchmarks/bench_gradient.py [--duration S] [--repeats N]``.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from ambujax import optimize as O


def _best(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best


def bench(duration=8.0, repeats=3, memory_duration=20.0):
    out = {}
    prob = O.make_problem(duration=duration)
    z = prob.space.initial()
    fwd = jax.jit(lambda zz: prob.evaluate(zz)[0])
    grad = jax.jit(jax.grad(lambda zz: prob.evaluate(zz)[0]))
    t0 = time.perf_counter()
    jax.block_until_ready(fwd(z))
    out["forward_compile_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(grad(z))
    out["gradient_compile_s"] = time.perf_counter() - t0
    out["forward_s"] = _best(lambda: fwd(z), repeats)
    out["gradient_s"] = _best(lambda: grad(z), repeats)
    n = sum(int(np.size(v)) for v in z.values())
    out["n_design_scalars"] = n
    out["ratio_gradient_over_forward"] = out["gradient_s"] / out["forward_s"]
    out["finite_difference_gradient_s_estimate"] = 2 * n * out["forward_s"]
    out["ratio_fd_over_ad_gradient"] = out["finite_difference_gradient_s_estimate"] / out[
        "gradient_s"]
    for remat in (False, True):
        one = O.make_problem(scenarios=(O.Scenario("watt", 20.0),), duration=memory_duration,
                             remat=remat)
        zz = one.space.initial()
        compiled = jax.jit(jax.grad(lambda q: one.evaluate(q)[0])).lower(zz).compile()
        mem = compiled.memory_analysis()
        out[f"gradient_memory_{memory_duration:g}s_remat_{remat}_MB"] = (
            (mem.temp_size_in_bytes + mem.argument_size_in_bytes + mem.output_size_in_bytes)
            / 2 ** 20 if mem is not None else float("nan"))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    res = bench(args.duration, args.repeats)
    for k, v in res.items():
        print(f"{k:44s} {v:.4g}" if isinstance(v, float) else f"{k:44s} {v}")
    if args.json:
        from ambujax import io

        io.write_json(args.json, res)


if __name__ == "__main__":
    main()
