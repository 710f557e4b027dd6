"""Benchmark: two versions of ambujax side by side in one process (before/after a change).

The design objective's forward evaluation and reverse-mode gradient, for two checkouts of the
code, interleaved in one process. Before/after figures taken from separate runs on a shared
machine differ by 10–20 % from run to run, more than many changes are worth; here both versions
are compiled first and then timed in alternation (round r times A, then B), so that both see
the same machine. Each version's best time over all rounds is reported, with the ratios
gradient/forward and after/before, and the largest difference between the two versions'
objective values and gradients (a speed change should not change the answer).

How: the `ambujax/` package of each checkout is copied into a temporary folder under its own
name (`_ambujax_cmp_a`, `_ambujax_cmp_b`; the package imports itself only relatively), and each
builds the same problem (`make_problem`, the default scenarios unless `--tiny`).

With ``--rides``, one 10 s ride of the passive, SOF and MRAC controllers of each checkout too
(its trajectory, and its metrics alone), each compiled with its checkout's own compiler options
(`ambujax._xla`; none for a checkout older than them), timed in the same rounds.

Run: ``python benchmarks/bench_compare.py BEFORE AFTER [--rounds R] [--repeats N]
[--duration S] [--rides] [--ride-duration S] [--json FILE]`` with BEFORE and AFTER the roots of
two checkouts (e.g. a ``git worktree`` of the previous commit and this one).
"""

from __future__ import annotations

import argparse
import importlib
import json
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
    return importlib.import_module(name + ".bench")


RIDE_KINDS = ("passive", "sof", "mrac")
"""The controllers of `--rides`: one 10 s Watt-hump ride each (`ambujax.bench._controller`)."""


def _options(name):
    """The compiler options a checkout compiles its own programs with (none before it had
    `ambujax._xla`)."""
    try:
        return importlib.import_module(name + "._xla").compiler_options()
    except ImportError:
        return {}


def _ride_programs(name, b, ride_s, dt):
    """Each `RIDE_KINDS` ride of checkout `name` (bench module `b`) compiled twice, with that
    checkout's own options: ``(kind, "trajectory" | "metrics") -> thunk``."""
    import jax
    import jax.numpy as jnp

    S = importlib.import_module(name + ".simulation")
    P = importlib.import_module(name + ".params")
    params, road, speed = P.Params(), b._bench_road(ride_s), jnp.asarray(20 / 3.6)
    opts = _options(name)
    out = {}
    for kind in RIDE_KINDS:
        ctl = b._controller(kind, params)

        def traj(p, c, s, S=S, road=road):
            return S.simulate(p, road, c, speed=s, duration=ride_s, dt=dt)

        def metrics(p, c, s, traj=traj, S=S):
            return S.ride_metrics(traj(p, c, s))

        for what, fn in (("trajectory", traj), ("metrics", metrics)):
            c = jax.jit(fn).lower(params, ctl, speed).compile(compiler_options=opts)
            out[(kind, what)] = (lambda c=c, a=(params, ctl, speed): c(*a))
    return out


def bench(before, after, duration=8.0, rounds=4, repeats=3, tiny=False, rides=False,
          ride_duration=10.0):
    """All figures as a dict (`tiny`: a smoke run on one short scenario, for tests). `rides`:
    also one ride of each `RIDE_KINDS` controller of `ride_duration` s, its trajectory and its
    metrics alone, compiled by each checkout with its own compiler options and timed in the
    same rounds (``{before,after}_{kind}_{trajectory,metrics}_s``)."""
    import jax
    from jax.flatten_util import ravel_pytree

    dt, scenarios = 1e-3, None
    with tempfile.TemporaryDirectory() as tmp:
        sys.path.insert(0, tmp)
        try:
            versions = {}
            for key, root in (("before", before), ("after", after)):
                b = _load(root, f"_ambujax_cmp_{key[0]}", Path(tmp))
                if tiny:
                    cfg = b.TINY
                    duration, dt = cfg["grad_duration"], cfg["dt"]
                    scenarios, rounds, repeats = b._quick_scenarios(cfg), 1, 1
                prob = b._problem(float(duration), dt, b._scenarios(scenarios), False)
                v, _ = ravel_pytree(prob.space.initial())
                fwd, grad = b._objective_programs(prob)
                t0 = time.perf_counter()
                value = float(jax.block_until_ready(fwd(v)))
                t_fc = time.perf_counter() - t0
                t0 = time.perf_counter()
                g = np.asarray(jax.block_until_ready(grad(v)))
                t_gc = time.perf_counter() - t0
                versions[key] = dict(bench=b, fwd=fwd, grad=grad, v=v, value=value, g=g,
                                     out={"forward_compile_s": t_fc, "gradient_compile_s": t_gc,
                                          "forward_s": np.inf, "gradient_s": np.inf},
                                     rides={})
                if rides:
                    ride_s = dt * 200 if tiny else float(ride_duration)
                    versions[key]["rides"] = _ride_programs(f"_ambujax_cmp_{key[0]}", b, ride_s,
                                                            dt)
                    for (kind, what), fn in versions[key]["rides"].items():
                        jax.block_until_ready(fn())
                        versions[key]["out"][f"{kind}_{what}_s"] = np.inf
            for _ in range(max(1, int(rounds))):
                for ver in versions.values():
                    b, fwd, grad, v, out = (ver[k] for k in ("bench", "fwd", "grad", "v", "out"))
                    out["forward_s"] = min(out["forward_s"], b._best(lambda: fwd(v), repeats))
                    out["gradient_s"] = min(out["gradient_s"], b._best(lambda: grad(v), repeats))
                    for (kind, what), fn in ver["rides"].items():
                        k = f"{kind}_{what}_s"
                        out[k] = min(out[k], b._best(fn, repeats))
        finally:
            sys.path.remove(tmp)
            for name in [m for m in sys.modules if m.startswith("_ambujax_cmp_")]:
                del sys.modules[name]
    res = {"before_root": str(before), "after_root": str(after), "duration_s": duration,
           "rounds": rounds, "repeats": repeats}
    for key, ver in versions.items():
        out = ver["out"]
        out["ratio_gradient_over_forward"] = out["gradient_s"] / out["forward_s"]
        res.update({f"{key}_{k}": float(x) for k, x in out.items()})
    a, b_ = versions["before"], versions["after"]
    res["objective_before"], res["objective_after"] = a["value"], b_["value"]
    res["objective_rel_diff"] = abs(b_["value"] - a["value"]) / max(abs(a["value"]), 1e-300)
    scale = float(np.max(np.abs(a["g"]))) if a["g"].size else 1.0
    res["gradient_max_rel_diff"] = (float(np.max(np.abs(b_["g"] - a["g"]))) / scale
                                    if a["g"].shape == b_["g"].shape and scale else float("nan"))
    res["speedup_forward"] = res["before_forward_s"] / res["after_forward_s"]
    res["speedup_gradient"] = res["before_gradient_s"] / res["after_gradient_s"]
    for k in [k for k in b_["out"] if k.split("_")[0] in RIDE_KINDS]:
        res[f"ride_after_over_before_{k[:-2]}"] = b_["out"][k] / a["out"][k]
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", help="root of the checkout timed first (e.g. the previous commit)")
    ap.add_argument("after", help="root of the checkout timed second (e.g. this one)")
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rides", action="store_true",
                    help="also time one passive, SOF and MRAC ride of each checkout")
    ap.add_argument("--ride-duration", type=float, default=10.0)
    ap.add_argument("--tiny", action="store_true", help="smoke run (tests)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    res = bench(args.before, args.after, args.duration, args.rounds, args.repeats, args.tiny,
                args.rides, args.ride_duration)
    res["machine"] = B.machine()
    return B.report(res, args.json)


if __name__ == "__main__":
    main()
