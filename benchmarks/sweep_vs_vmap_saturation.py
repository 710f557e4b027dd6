"""Investigation (not a benchmark): sweep vs a plain vmap of `simulate` where the motors saturate.

An MRAC with small motors (`motor.peak_force`) and high adaptation rates (`mrac.gamma_x`) on the
step (or Watt-hump) road, evaluated

* by `ambujax.analysis.sweep.sweep` (a grid), and
* by a plain `jax.jit(jax.vmap(simulate))` over the same points, with the MRAC built three ways:
  as the sweep and `DesignSpace.controller` build it (designed on the *point's* vehicle, the
  design space's defaults, γ_r = γ_Θ = 3e6); `MRAC.from_params(point, gamma_x=γ)` (its own
  defaults; γ_r = γ_Θ = 1e7 until issue 13 made `mrac.DEFAULT_GAMMA` = 3e6 the one default, so
  these two now agree); and designed once on the *default* vehicle, as
  ``DesignSpace.controller(z)`` gives it when only the ride's ``motor.peak_force`` is changed
  afterwards (its freeze threshold stays at 85 % of 1488 N);

then every point's sensitivity to rounding on one code path (all inputs traced): each input
(peak force, γ_x, speed) moved by 1 ulp (`np.nextafter`), one point per call (vmap batch 1) vs
all points in one vmap, no outer jit, no jit at all (`jax.disable_jit`, two points), float32;
the speed as a Python constant inside the jit (folded by XLA) instead of a traced value; and
cheap by-products of the ride (how long adaptation was frozen, an estimate sat on its
projection box, a command exceeded the peak force).

Run: ``python benchmarks/sweep_vs_vmap_saturation.py [--road step|watt] [--duration S]
[--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

try:
    import ambujax  # noqa: F401
except ImportError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import equinox as eqx
import jax
import jax.numpy as jnp

import ambujax as aj
from ambujax import simulation as S
from ambujax.analysis import sweep as SW
from ambujax.analysis.sweep import plan as SWP
from ambujax.controllers import MRAC
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)

PEAKS = (150.0, 300.0, 600.0, 1488.0)
GAMMAS = (3e6, 3e7, 1e8)


def _rel(a, b):
    return abs(a - b) / max(abs(b), 1e-300)


def run(road_spec="step", duration=3.0, dt=1e-3, eager_points=(0, -1)):
    case = SW.Case(road=road_spec, controller="mrac", duration=duration, dt=dt)
    t0 = time.perf_counter()
    ds = SW.sweep(case, {"motor.peak_force": list(PEAKS), "mrac.gamma_x": list(GAMMAS)},
                  progress=False)
    t_sweep = time.perf_counter() - t0
    sel = [{"motor.peak_force": p, "mrac.gamma_x": g} for p in PEAKS for g in GAMMAS]
    a_sweep = np.array([float(ds["a_w"].sel(s)) for s in sel])
    f_sweep = np.array([float(ds["max_force_cmd"].sel(s)) for s in sel])

    settings = SWP._settings({}, "mrac")
    road = aj.road.parse_road(case.road)
    base = aj.Params()

    def controller(p, gamma, how, dtype):
        if how == "sweep":
            kw = {k: jnp.asarray(v, dtype) for k, v in settings.items()}
            kw["gamma_x"] = jnp.asarray(gamma, dtype)
            return aj.controllers.get("mrac").make(p, kw)
        if how == "from_params_defaults":
            return MRAC.from_params(p, gamma_x=gamma)
        return controller(base, gamma, "sweep", dtype)  # designed on the default vehicle

    def ride(peak, gamma, speed, how="sweep", dtype=float):
        p = eqx.tree_at(lambda q: q.motor.peak_force, base, peak)
        c = controller(p, gamma, how, dtype)
        tr = S.simulate(p, road, c, speed=speed, duration=duration, dt=dt,
                        dtype=None if dtype is float else dtype)
        cs = tr.controller_state
        _, gains0, half, *_ = c.init(dt).discrete
        on_box = jnp.any(jnp.abs(cs.gains - gains0[None]) >= half[None] * (1 - 1e-9),
                         axis=(1, 2))
        ind = jnp.stack([jnp.mean(cs.freeze < 1.0), jnp.min(cs.freeze), jnp.mean(on_box),
                         jnp.mean(jnp.any(jnp.abs(tr.force_cmd) > peak, axis=1))])
        return S.ride_metrics(tr)["a_w"], ind

    n = len(sel)
    pk = jnp.asarray([s["motor.peak_force"] for s in sel])
    gm = jnp.asarray([s["mrac.gamma_x"] for s in sel])
    v0 = float(case.speed)
    sp = jnp.full(n, v0)

    def batch(how="sweep", dtype=float):
        return jax.jit(jax.vmap(lambda p, g, v: ride(p, g, v, how, dtype)))

    a_vmap, ind = (np.asarray(x) for x in batch()(pk, gm, sp))
    a_params = np.asarray(batch("from_params_defaults")(pk, gm, sp)[0])
    a_default = np.asarray(batch("default_vehicle")(pk, gm, sp)[0])
    a_f32 = np.asarray(batch(dtype=jnp.float32)(pk.astype(jnp.float32), gm.astype(jnp.float32),
                                                 sp.astype(jnp.float32))[0])
    single = jax.jit(lambda p, g, v: ride(p, g, v)[0])
    a_one = np.array([float(single(pk[i], gm[i], sp[i])) for i in range(n)])
    a_nojit = np.array([float(ride(pk[i], gm[i], sp[i])[0]) for i in range(n)])
    const = jax.jit(jax.vmap(lambda p, g: ride(p, g, v0)[0]))  # speed folded into the program
    a_const = np.asarray(const(pk, gm))
    eager = {}
    for i in eager_points:
        with jax.disable_jit():
            eager[i % n] = float(ride(pk[i], gm[i], sp[i])[0])
    # 1 ulp up and down in each input, all perturbed points in one call.
    pert = []
    for which in range(3):
        for direction in (np.inf, -np.inf):
            cols = [np.asarray(pk), np.asarray(gm), np.asarray(sp)]
            cols[which] = np.nextafter(cols[which], direction)
            pert.append(cols)
    cols = [jnp.asarray(np.concatenate([c[j] for c in pert])) for j in range(3)]
    a_pert = np.asarray(batch()(*cols)[0]).reshape(len(pert), n)
    ulp = np.max(np.abs(a_pert - a_vmap[None, :]), axis=0) / np.abs(a_vmap)

    rows = []
    for i in range(n):
        rows.append({
            "peak_force": float(pk[i]), "gamma_x": float(gm[i]),
            "max_cmd_over_peak": f_sweep[i] / float(pk[i]), "a_w_sweep": a_sweep[i],
            "vmap_vs_sweep": _rel(a_vmap[i], a_sweep[i]),
            "from_params_defaults_vs_sweep": _rel(a_params[i], a_sweep[i]),
            "default_vehicle_vs_sweep": _rel(a_default[i], a_sweep[i]),
            "batch1_vs_vmap": _rel(a_one[i], a_vmap[i]),
            "no_outer_jit_vs_vmap": _rel(a_nojit[i], a_vmap[i]),
            "disable_jit_vs_vmap": _rel(eager[i], a_vmap[i]) if i in eager else float("nan"),
            "one_ulp_max": float(ulp[i]),
            "const_speed_vs_vmap": _rel(a_const[i], a_vmap[i]),
            "float32_vs_vmap": _rel(a_f32[i], a_vmap[i]),
            "frozen_fraction": float(ind[i, 0]), "min_freeze": float(ind[i, 1]),
            "on_box_fraction": float(ind[i, 2]), "cmd_over_peak_fraction": float(ind[i, 3]),
        })
    return {"road": road_spec, "duration_s": duration, "dt_s": dt, "sweep_s": t_sweep,
            "points": rows}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--road", default="step")
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    out = run(args.road, args.duration)
    keys = list(out["points"][0])
    print(f"road {out['road']}, {out['duration_s']} s at dt = {out['dt_s']} s")
    print(" ".join(f"{k[:12]:>12s}" for k in keys))
    for row in out["points"]:
        print(" ".join(f"{row[k]:12.3g}" for k in keys))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
