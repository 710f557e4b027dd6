"""Benchmark: the cost of the discretization's matrix exponential, two checkouts side by side.

What a change to `ambujax._lti` (the matrix exponential behind `c2d`) costs where it is paid:

* ``c2d``: the plant's discretization alone (the 47 x 47 augmented matrix of the default
  design), jitted, one design and a vmapped batch of 64 (under `jax.vmap` every conditional
  squaring becomes a select, so the batch pays for all of them);
* ``simulate``: one `ambujax.simulate` call from cold (compile + run, the number a user sees
  first) and its steady run time, for a 10 s Watt-hump ride at 1 kHz, passive and MRAC;
* ``batch64``: a jit(vmap) of 64 distinct designs (MRAC, 10 s), compile + run and steady run;
* ``grad``: reverse-mode gradient of a_w (MRAC, 4 s) with respect to all physical parameters,
  compile + run and steady run.

Both versions are loaded in one process (as `bench_compare.py` does: each checkout's
`ambujax/` copied under its own name) and timed in alternation, round by round; compile times
are taken after `jax.clear_caches()` so every round compiles anew. Each figure is the best over
the rounds; the ratio after/before is printed beside it.

Run: ``python benchmarks/bench_expm.py BEFORE AFTER [--rounds R] [--repeats N] [--json FILE]``
with BEFORE and AFTER the roots of two checkouts (e.g. ``git archive`` of the previous commit
unpacked in a temporary folder, and this one).
"""

from __future__ import annotations

import argparse
import importlib
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

try:
    import ambujax  # noqa: F401
except ImportError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ambujax import bench as B
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)


def _load(root: Path, name: str, into: Path):
    src = Path(root) / "ambujax"
    if not (src / "__init__.py").is_file():
        raise SystemExit(f"{root} has no ambujax/ package; give the root of a checkout.")
    shutil.copytree(src, into / name, ignore=shutil.ignore_patterns("__pycache__"))
    return importlib.import_module(name)


def _cases(aj, duration, batch, grad_duration):
    """name -> a fresh callable (a new trace each time it is built)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    S = aj.simulation
    M = aj.model
    lti = importlib.import_module(aj.__name__ + "._lti")
    p0 = aj.Params()
    road = aj.road.WattHump(start=1.0)

    model = M.build_model(p0)
    ss = M.state_space(model)
    pel = M.acceleration_output(model, model.patient_rows[:1])
    head = M.acceleration_output(model, model.patient_rows[1:])
    a, b_u, b_r, _, _ = S._augmented_system(model, ss, pel, head, jnp.float64)
    b_u = jnp.concatenate([b_u, jnp.zeros((a.shape[0], 1))], axis=1)
    dt = jnp.asarray(1e-3)
    scales = jnp.linspace(0.5, 2.0, batch)

    def c2d_one():
        f = jax.jit(lambda a: lti.c2d(a, b_u, b_r, dt))
        return lambda: f(a)

    def c2d_batch():
        f = jax.jit(jax.vmap(lambda s: lti.c2d(a * s, b_u, b_r, dt)))
        return lambda: f(scales)

    def simulate(ctl):
        def build():
            c = aj.Passive() if ctl == "passive" else aj.MRAC.from_params(p0)
            return lambda: S.simulate(p0, road, c, duration=duration).pelvis_wk
        return build

    vol, damp, mass = B._designs(batch)

    def batch64():
        def one(v, d, m):
            p = eqx.tree_at(lambda q: (q.air_spring.volume, q.air_spring.damping,
                                       q.compartment.mass), p0, (v, d, m))
            tr = S.simulate(p, road, aj.MRAC.from_params(p), duration=duration)
            return S.ride_metrics(tr)["a_w"]
        f = jax.jit(jax.vmap(one))
        return lambda: f(vol, damp, mass)

    def grad():
        ctl = aj.MRAC.from_params(p0)
        f = jax.jit(jax.grad(lambda p: S.ride_metrics(
            S.simulate(p, road, ctl, duration=grad_duration))["a_w"]))
        return lambda: f(p0)

    return {"c2d_single": c2d_one, f"c2d_vmap{batch}": c2d_batch,
            "simulate_passive": simulate("passive"), "simulate_mrac": simulate("mrac"),
            f"batch{batch}_mrac": batch64, "grad_mrac": grad}


def bench(before, after, duration=10.0, batch=64, grad_duration=4.0, rounds=3, repeats=3,
          tiny=False):
    import jax

    if tiny:
        duration, batch, grad_duration, rounds, repeats = 0.05, 2, 0.05, 1, 1
    res = {"duration_s": duration, "batch": batch, "grad_duration_s": grad_duration,
           "rounds": rounds, "repeats": repeats}
    with tempfile.TemporaryDirectory() as tmp:
        sys.path.insert(0, tmp)
        try:
            mods = {key: _load(root, f"_ambujax_cmp_{key[0]}", Path(tmp))
                    for key, root in (("before", before), ("after", after))}
            cases = {key: _cases(aj, duration, batch, grad_duration) for key, aj in mods.items()}
            first = {key: {} for key in mods}
            steady = {key: {} for key in mods}
            values = {key: {} for key in mods}
            for _ in range(max(1, rounds)):
                for name in cases["before"]:
                    for key in mods:
                        jax.clear_caches()
                        fn = cases[key][name]()
                        t0 = time.perf_counter()
                        out = jax.block_until_ready(fn())
                        t_first = time.perf_counter() - t0
                        t_run = B._best(fn, repeats)
                        first[key][name] = min(first[key].get(name, np.inf), t_first)
                        steady[key][name] = min(steady[key].get(name, np.inf), t_run)
                        values[key][name] = np.concatenate(
                            [np.ravel(np.asarray(x, float))
                             for x in jax.tree_util.tree_leaves(out)])
        finally:
            sys.path.remove(tmp)
            for name in [m for m in sys.modules if m.startswith("_ambujax_cmp_")]:
                del sys.modules[name]
    for name in first["before"]:
        for kind, table in (("first_call", first), ("run", steady)):
            b, a = table["before"][name], table["after"][name]
            res[f"{name}_{kind}_before_s"] = float(b)
            res[f"{name}_{kind}_after_s"] = float(a)
            res[f"{name}_{kind}_after_over_before"] = float(a / b)
        res[f"{name}_max_rel_diff"] = B._rel_diff(values["after"][name], values["before"][name])
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", help="root of the checkout timed first (e.g. the previous commit)")
    ap.add_argument("after", help="root of the checkout timed second (e.g. this one)")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--grad-duration", type=float, default=4.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--tiny", action="store_true", help="smoke run (tests)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    res = bench(args.before, args.after, args.duration, args.batch, args.grad_duration,
                args.rounds, args.repeats, args.tiny)
    res["machine"] = B.machine()
    return B.report(res, args.json)


if __name__ == "__main__":
    main()
