"""What a controller can measure.

A controller never sees the road, the true load or the plant's internal states: it sees the
readings of the sensors fitted to the AVI units and the two bodies, sampled at the controller
rate. Accelerations have a direct feedthrough of the motor forces; at sample ``k`` the
accelerometers read the force held over the previous interval (the left limit).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from . import model as _model
from ._ops import split


class Measurement(eqx.Module):
    """One sample of every sensor, each of shape (4,) in the corner order FL, FR, RL, RR."""

    stroke: jax.Array
    """AVI stroke from the motors' hall encoders, compartment minus body (m)."""
    stroke_rate: jax.Array
    """AVI stroke rate (m/s)."""
    comp_velocity: jax.Array
    """Absolute vertical velocity of the compartment floor at the mounts (m/s), from the
    compartment IMU."""
    body_velocity: jax.Array
    """Absolute vertical velocity of the body at the mounts (m/s), from the body IMU."""
    comp_acceleration: jax.Array
    """Vertical acceleration of the compartment floor at the mounts (m/s²)."""
    body_acceleration: jax.Array
    """Vertical acceleration of the body at the mounts (m/s²)."""


_FIELDS = ("stroke", "stroke_rate", "comp_velocity", "body_velocity", "comp_acceleration",
           "body_acceleration")


def sensor_output(model: _model.Model) -> _model.Output:
    """The stacked (24-row) linear output of all sensors, in the order of `Measurement`."""
    outs = [
        _model.displacement_output(model, model.stroke_rows),
        _model.velocity_output(model, model.stroke_rows),
        _model.velocity_output(model, model.comp_mount_rows),
        _model.velocity_output(model, model.body_mount_rows),
        _model.acceleration_output(model, model.comp_mount_rows),
        _model.acceleration_output(model, model.body_mount_rows),
    ]
    return _model.Output(
        jnp.concatenate([o.c for o in outs]),
        jnp.concatenate([o.d_u for o in outs]),
        jnp.concatenate([o.d_r for o in outs]),
    )


def from_readings(y) -> Measurement:
    """Split the stacked (24,) readings of `sensor_output` into a `Measurement`."""
    return Measurement(*split(y, (4,) * len(_FIELDS)))


def measure(output: _model.Output, x, u_prev, r) -> Measurement:
    """Evaluate the sensors for plant state `x`, held motor force `u_prev` and road `r`."""
    return from_readings(output(x, u_prev, r))
