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

    def init(self):
        return ()

    def step(self, state, meas, dt):
        return -self.gain * meas.comp_velocity, state
