"""Skyhook damping on the absolute velocity of the compartment."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .._checks import NONNEGATIVE, check_range
from .. import sensors as _sensors
from .base import StaticFeedback
from .registry import ControllerSpec, Tunable, register


def _gain(x):
    try:
        return jnp.asarray(x, float)
    except (TypeError, ValueError):
        raise ValueError(f"Skyhook.gain = {x!r} must be a number (N s/m), or one per AVI unit, "
                         "shape (4,).") from None


DEFAULT_GAIN = 3000.0
"""Default skyhook damping per AVI unit (N s/m)."""


class Skyhook(StaticFeedback):
    """Each motor pushes against the compartment's absolute vertical velocity at its mount, as a
    damper to an inertial "sky" would: ``F_i = −c_sky v_i`` (the classical skyhook of Karnopp).

    `gain` may be a scalar or a (4,) array of per-mount gains.
    """

    gain: jax.Array = eqx.field(converter=_gain, default=DEFAULT_GAIN)
    """Skyhook damping per AVI unit (N s/m)."""

    def __check_init__(self):
        if jnp.ndim(self.gain) not in (0, 1) or (jnp.ndim(self.gain) == 1
                                                  and jnp.shape(self.gain) != (4,)):
            raise ValueError(
                f"Skyhook gain has shape {jnp.shape(self.gain)}; give a scalar or one gain per "
                "AVI unit, shape (4,)."
            )
        check_range("Skyhook.gain", self.gain, NONNEGATIVE, "N s/m",
                    "It is a damper's coefficient.")  # tracers: skipped

    def readout(self):
        """``−c_sky`` on each mount's compartment velocity."""
        gain = jnp.broadcast_to(self.gain, (4,))
        return _sensors.readout(4, gain.dtype, comp_velocity=-jnp.diag(gain))


SPEC = register(ControllerSpec(
    name="skyhook", cls=Skyhook, build=lambda params, gain: Skyhook(gain),
    tunables=(Tunable("gain", DEFAULT_GAIN, 100.0, 3e4, "log", "N s/m",
                      "skyhook damping per AVI unit", NONNEGATIVE),),
    summary="skyhook damping of the compartment's absolute velocity at each mount"))
