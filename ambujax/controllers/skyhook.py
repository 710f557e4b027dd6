"""Skyhook damping on the absolute velocity of the compartment."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .base import Controller


class Skyhook(Controller):
    """Each motor pushes against the compartment's absolute vertical velocity at its mount, as a
    damper to an inertial "sky" would: ``F_i = −c_sky v_i`` (the classical skyhook of Karnopp).

    `gain` may be a scalar or a (4,) array of per-mount gains.
    """

    gain: jax.Array = eqx.field(converter=lambda x: jnp.asarray(x, float), default=3000.0)
    """Skyhook damping per AVI unit (N s/m)."""

    def __check_init__(self):
        if jnp.ndim(self.gain) not in (0, 1) or (jnp.ndim(self.gain) == 1
                                                  and jnp.shape(self.gain) != (4,)):
            raise ValueError(
                f"Skyhook gain has shape {jnp.shape(self.gain)}; give a scalar or one gain per "
                "AVI unit, shape (4,)."
            )
        if not isinstance(self.gain, jax.core.Tracer) and bool(jnp.any(self.gain < 0)):
            raise ValueError(f"Skyhook gain = {self.gain} N s/m must be >= 0 (a damper).")

    def init(self, dt):
        return ()

    def step(self, state, meas, dt):
        return -self.gain * meas.comp_velocity, state
