"""An analytic constrained problem with a known optimum, shaped like `ambujax.design.Problem`
(``space.initial``, ``space.describe``, ``evaluate``), for the optimizer's and the run folders'
tests: fast, and its answer is known exactly."""

import types

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


class _Space(eqx.Module):
    """A minimal design space for analytic problems: z is the design itself."""

    x0: jax.Array

    @property
    def variables(self):
        """Its one variable's description (as `ambujax.design.Variable`: a name)."""
        return (types.SimpleNamespace(name="x"),)

    def initial(self):
        return {"x": self.x0}

    def describe(self, z):
        return {"x": {"value": np.asarray(z["x"]).tolist(), "unit": "-", "lower": -1e9,
                      "upper": 1e9, "scale": "linear"}}


class Analytic(eqx.Module):
    """minimize (x0 − 2)² + (x1 − 1)²  subject to  x0 + x1 ≤ 1 and x0 ≤ 0.8.

    KKT: the first constraint is active, the second not; optimum x = (1, 0), multiplier 2.
    With `nan_beyond`, designs with x0 > nan_beyond simulate to NaN and a failed status.
    """

    space: _Space
    nan_beyond: float = eqx.field(static=True, default=np.inf)
    margin: float = 0.0
    """Required margin, as `ambujax.design.Problem.margin` (the analytic tests use none)."""

    def evaluate(self, z):
        x = z["x"]
        obj = (x[0] - 2.0) ** 2 + (x[1] - 1.0) ** 2
        g = jnp.stack([x[0] + x[1] - 1.0, x[0] - 0.8 - 10.0])  # second one never active
        bad = x[0] > self.nan_beyond
        obj = jnp.where(bad, jnp.nan, obj)
        aux = {"g_true": g[None, :], "smooth_gap": jnp.zeros((1, 3)),
               "status": jnp.where(bad, 1, 0)[None]}
        return obj, g, aux


def analytic(**kw):
    """The `Analytic` problem started at x = (0, 0)."""
    return Analytic(space=_Space(jnp.array([0.0, 0.0])), **kw)
