"""Investigation: on the ideal step road (edge at 1.0 m, 20 km/h, dt = 1 ms the front axle meets
the edge exactly at sample 180), 1-ulp perturbations of each input within one compiled program.

Run: ``python benchmarks/step_edge_ulp.py``.
"""
import sys
from pathlib import Path

import numpy as np

try:
    import ambujax  # noqa: F401
except ImportError:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import equinox as eqx
import jax
import jax.numpy as jnp

import ambujax as aj
from ambujax import simulation as S
from ambujax.analysis.sweep import plan as SWP
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)

settings = SWP._settings({}, "mrac")
base = aj.Params()


def ride(peak, gamma, speed, ramp):
    p = eqx.tree_at(lambda q: q.motor.peak_force, base, peak)
    kw = {k: jnp.asarray(v) for k, v in settings.items()}
    kw["gamma_x"] = gamma
    tr = S.simulate(p, aj.road.Step(ramp=ramp), aj.controllers.get("mrac").make(p, kw),
                    speed=speed, duration=3.0)
    return S.ride_metrics(tr)["a_w"]


one = jax.jit(ride)
v0 = 20 / 3.6
for ramp in (0.0, 0.1):
    for peak, gamma in ((150.0, 1e8), (1488.0, 3e6)):
        x0 = [peak, gamma, v0]
        a0 = float(one(*map(jnp.asarray, x0), jnp.asarray(ramp)))
        out = []
        for i, name in enumerate(("peak", "gamma_x", "speed")):
            for d in (np.inf, -np.inf):
                x = list(x0)
                x[i] = np.nextafter(x[i], d)
                a = float(one(*map(jnp.asarray, x), jnp.asarray(ramp)))
                out.append(f"{name}{'+' if d > 0 else '-'}1ulp {abs(a - a0) / a0:.1e}")
        print(f"ramp {ramp} m, peak {peak:g} N, gamma_x {gamma:g}: a_w {a0:.6f};", ", ".join(out),
              flush=True)
