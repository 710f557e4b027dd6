"""Benchmark: one closed-loop simulation of 10 s at 1 kHz (10 000 controller samples).

Measured in one process, side by side (ambujax in `ambujax.bench`, the baselines in
`baselines.py` beside this script):

* **ambujax** — `ambujax.simulate` jit-compiled (exact ZOH/FOH discretization, the Wk/Wj filters
  on the recorded ride, every output of the trajectory) for the passive, skyhook and MRAC loops:
  compile time (first call) and steady run time (best of N calls after compilation) reported
  separately, and the number of traces (must be 1 per controller);
* **scipy RK45, MRAC** — the same sampled-data loop in numpy: the plant's continuous state space
  integrated by `scipy.integrate.solve_ivp` (RK45, rtol 1e-6) over each 1 ms interval with the
  motor force held, the MRAC's law evaluated in numpy at each sample (`baselines.NumpyMRAC`);
* **scipy RK45, passive** — one `solve_ivp` over the ride on the continuous passive plant;
* **python-control** `forced_response`, passive — the LTI plant, the road sampled at 1 kHz;
* **numpy loop** — ambujax's exact discrete recurrence (passive) stepped in a Python loop;
* **the loop's floor** — a bare `jax.lax.scan` of the loop's shape on ambujax's passive plant
  (`ambujax.bench.floor`: the 44 x 20 and 44 x 4 step matrices, a 4 x 24 static feedback through
  tanh, state and force recorded, the simulator's unroll), and each ride's time split into its
  stages, each compiled on its own (`ambujax.bench.breakdown`: set-up, loop, assembly with the
  filters, metrics), every time also as a multiple of the floor (``*_over_floor``), with the
  kernels per sample in each compiled loop; and **the floor's bound** (``bound_*``: the floor's
  loop with the least work around it that a ride's metrics need, `ambujax.bench._bound_program`);
* **a ride's metrics, two ways** (`ambujax.bench.save_choices`): the trajectory and then
  `ride_metrics` of it, against ``simulate(..., save="metrics")``, alternated.

Each baseline's pelvis acceleration (MRAC: and motor force) is compared with ambujax's
(``*_max_rel_diff_*``: max |difference| / max |ambujax|). Ratios are baseline time / ambujax time.

Run: ``python benchmarks/bench_simulate.py [--repeats N] [--duration S] [--scipy-duration S]
[--no-scipy] [--json FILE]``. ``--scipy-duration`` shortens the scipy MRAC loop (its time is
scaled to the full ride, its agreement checked over the shorter one).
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
from ambujax import simulation as S  # noqa: E402
import baselines  # noqa: E402
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)


def bench(duration=10.0, dt=1e-3, repeats=5, scipy_run=True, scipy_duration=None,
          controllers=("passive", "skyhook", "mrac"), tiny=False):
    """All figures as a dict (`tiny`: a seconds-long smoke run, for tests)."""
    if tiny:
        cfg = B.TINY
        duration, dt, repeats = cfg["sim_duration"], cfg["dt"], 1
        controllers = ("passive", "mrac")
    which = ("scipy", "control", "numpy") if scipy_run else ("numpy",)
    out = baselines.compare_forward(duration, dt, repeats, controllers, which,
                                    baseline_duration=scipy_duration)
    out.update(B.floor_table(duration, dt, repeats,
                             controllers=("passive",) if tiny else ("passive", "sof", "mrac")))
    for kind in controllers:
        out[f"ambujax_{kind}_over_floor"] = out[f"ambujax_{kind}_run_s"] / out["floor_run_s"]
    out.update(B.save_choices(duration, dt, repeats,
                              controllers=("passive",) if tiny else ("passive", "sof", "mrac")))
    out["machine"] = B.machine()
    out["versions"] = B.versions()
    if tiny:
        return out
    # Does the public `simulate` (no jit of ours around it) recompile when called again with the
    # same settings? (It must not: it is cached on the settings and the PyTree structure.)
    import jax

    import ambujax as aj

    p = aj.Params()
    jax.block_until_ready(aj.simulate(p, aj.WattHump(), duration=10 * dt, dt=dt).x)
    before = S.traces()
    jax.block_until_ready(aj.simulate(p, aj.WattHump(), duration=10 * dt, dt=dt).x)
    out["public_simulate_retraces_on_second_call"] = S.traces() - before
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--scipy-duration", type=float, default=None,
                    help="ride length of the scipy MRAC loop (default: --duration)")
    ap.add_argument("--no-scipy", action="store_true")
    ap.add_argument("--tiny", action="store_true", help="smoke run (tests)")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    res = bench(duration=args.duration, repeats=args.repeats, scipy_run=not args.no_scipy,
                scipy_duration=args.scipy_duration, tiny=args.tiny)
    return B.report(res, args.json)


if __name__ == "__main__":
    main()
