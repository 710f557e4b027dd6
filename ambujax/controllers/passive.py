"""Passive AVI: the motors are off and the air springs and dampers do the isolating."""

from __future__ import annotations

import jax.numpy as jnp

from .base import Controller
from .registry import ControllerSpec, register


class Passive(Controller):
    """Motors off: zero force at every sample."""

    def init(self, dt):
        return ()

    def step(self, state, meas, dt):
        return jnp.zeros_like(meas.stroke), state


SPEC = register(ControllerSpec(name="passive", cls=Passive, build=lambda params: Passive(),
                               summary="motors off: air springs and dampers only"))
