"""Benchmark: one 10 s closed-loop simulation at 1 kHz (10 000 controller samples).

Measured in one process, side by side:

* **ambujax** — `ambujax.simulate` (jit-compiled `lax.scan`, exact ZOH/FOH discretization and the
  Wk/Wj filters as extra states); compile time (first call) and steady run time (best of N calls
  after compilation, `block_until_ready`) reported separately;
* **numpy loop** — the same discrete recurrence (same matrices) stepped in a Python loop with
  numpy: what a hand-written sampled-data simulator costs;
* **scipy RK45** — `scipy.integrate.solve_ivp` (RK45, rtol 1e-6) on the continuous passive plant:
  the usual variable-step reference.

Run: ``python benchmarks/bench_simulate.py [--repeats N] [--json FILE]``. Figures are ratios of
times measured in this one run; the machine is shared, so absolute numbers vary between runs.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import numpy as np

import ambujax as aj
from ambujax import model as M
from ambujax import simulation as S
from ambujax._lti import c2d


def _time(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench(duration=10.0, dt=1e-3, repeats=5, scipy_run=True):
    params = aj.Params()
    road = aj.WattHump(start=1.0)
    speed = 20 / 3.6
    out = {"duration_s": duration, "dt_s": dt, "samples": int(round(duration / dt))}

    controllers = (("passive", aj.Passive()), ("skyhook", aj.Skyhook(3000.0)),
                   ("mrac", aj.MRAC.from_params(params, gamma_x=3e6, gamma_r=3e6,
                                                gamma_theta=3e6)))
    for name, ctl in controllers:
        before = S.TRACE_COUNT
        t0 = time.perf_counter()
        jax.block_until_ready(aj.simulate(params, road, ctl, speed=speed, duration=duration,
                                          dt=dt).x)
        compile_s = time.perf_counter() - t0
        run_s = _time(lambda: jax.block_until_ready(
            aj.simulate(params, road, ctl, speed=speed, duration=duration, dt=dt).x), repeats)
        out[f"ambujax_{name}_compile_s"] = compile_s
        out[f"ambujax_{name}_run_s"] = run_s
        out[f"ambujax_{name}_traces"] = S.TRACE_COUNT - before

    # The same discrete recurrence in a numpy loop (passive: no controller, plant only).
    model = M.build_model(params, "isolated")
    ss = M.state_space(model)
    phi, g_u, g_0, g_1 = (np.asarray(a) for a in c2d(ss.a, ss.b_u, ss.b_r, dt))
    n = out["samples"]
    t = np.arange(n + 1) * dt
    r = np.asarray(aj.road.wheel_inputs(road, speed, params.geometry.wheelbase, t))

    def numpy_loop():
        x = np.zeros(phi.shape[0])
        xs = np.empty((n, x.size))
        for k in range(n):
            xs[k] = x
            x = phi @ x + g_0 @ r[k] + g_1 @ r[k + 1]
        return xs

    out["numpy_loop_passive_run_s"] = _time(numpy_loop, max(1, repeats // 2))

    if scipy_run:
        from scipy.integrate import solve_ivp

        a, br = np.asarray(ss.a), np.asarray(ss.b_r)
        rgrid = r  # linear interpolation of the sampled road, as the simulator assumes

        def rhs(tt, x):
            k = min(int(tt / dt), n - 1)
            frac = tt / dt - k
            return a @ x + br @ ((1 - frac) * rgrid[k] + frac * rgrid[k + 1])

        out["scipy_rk45_passive_run_s"] = _time(
            lambda: solve_ivp(rhs, (0, t[n - 1]), np.zeros(a.shape[0]), method="RK45",
                              rtol=1e-6, t_eval=t[:n]), 1)

    p = out["ambujax_passive_run_s"]
    out["ratio_numpy_loop_over_ambujax"] = out["numpy_loop_passive_run_s"] / p
    if scipy_run:
        out["ratio_scipy_rk45_over_ambujax"] = out["scipy_rk45_passive_run_s"] / p
    out["machine"] = f"{platform.machine()}, {platform.processor() or 'cpu'}, " \
                     f"jax {jax.__version__}, {jax.devices()[0].platform}"
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--no-scipy", action="store_true")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    res = bench(duration=args.duration, repeats=args.repeats, scipy_run=not args.no_scipy)
    for k, v in res.items():
        print(f"{k:36s} {v:.4g}" if isinstance(v, float) else f"{k:36s} {v}")
    if args.json:
        from ambujax import io

        io.write_json(args.json, res)


if __name__ == "__main__":
    main()
