"""What a controller can measure.

A controller never sees the road, the true load or the plant's internal states: it sees the
readings of the sensors fitted to the AVI units and the two bodies, sampled at the controller
rate. Accelerations have a direct feedthrough of the motor forces; at sample ``k`` the
accelerometers read the force held over the previous interval (the left limit).

Two sets of sensors:

* the **mount sensors** (24 readings), which every controller gets: at each AVI unit its stroke
  and stroke rate, and the compartment's and the body's vertical velocity and acceleration;
* the **chassis sensors** (13 readings), given only to controllers that declare
  ``chassis_sensors = True`` (a class attribute; the wheelbase preview): what an active-suspension
  vehicle measures at its wheels — suspension deflection (body minus wheel) and its rate, and the
  wheel-hub acceleration, at each wheel — and the vehicle speed from the CAN bus. The others do
  not pay for them in the loop.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from . import model as _model
from ._ops import split


class Measurement(eqx.Module):
    """One sample of every sensor, each of shape (4,) in the corner order FL, FR, RL, RR (the
    speed a scalar). The chassis fields are None for controllers without ``chassis_sensors``."""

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
    suspension: jax.Array | None = None
    """Suspension deflection at the wheels, body minus wheel (m), from the ride-height sensors
    (chassis sensor; corner order of the wheels FL, FR, RL, RR)."""
    suspension_rate: jax.Array | None = None
    """Suspension deflection rate at the wheels (m/s) (chassis sensor)."""
    hub_acceleration: jax.Array | None = None
    """Vertical acceleration of the wheel hubs (m/s²) (chassis sensor)."""
    speed: jax.Array | None = None
    """Vehicle speed (m/s), from the CAN bus (chassis sensor; a scalar)."""


_FIELDS = ("stroke", "stroke_rate", "comp_velocity", "body_velocity", "comp_acceleration",
           "body_acceleration")
"""The mount sensors, in the order of their readings (four each)."""
MOUNT_FIELDS = _FIELDS
CHASSIS_FIELDS = ("suspension", "suspension_rate", "hub_acceleration", "speed")
"""The chassis sensors, in the order of their readings (four each, the speed one)."""
CHASSIS_SIZES = (4, 4, 4, 1)
N_MOUNT = 4 * len(_FIELDS)
"""Readings of the mount sensors (24)."""
N_CHASSIS = sum(CHASSIS_SIZES)
"""Readings of the chassis sensors (13)."""


def wants_chassis(controller) -> bool:
    """Whether `controller` reads the chassis sensors (its class attribute
    ``chassis_sensors``)."""
    return bool(getattr(type(controller), "chassis_sensors", False))


def sensor_output(model: _model.Model, chassis: bool = False) -> _model.Output:
    """The stacked linear output of the sensors, in the order of `Measurement`: the 24 mount
    readings, and with `chassis` the 13 chassis readings after them (the speed's row is zero:
    the speed is not a function of the plant state; the simulator adds it)."""
    outs = [
        _model.displacement_output(model, model.stroke_rows),
        _model.velocity_output(model, model.stroke_rows),
        _model.velocity_output(model, model.comp_mount_rows),
        _model.velocity_output(model, model.body_mount_rows),
        _model.acceleration_output(model, model.comp_mount_rows),
        _model.acceleration_output(model, model.body_mount_rows),
    ]
    if chassis:
        n = model.n_states
        dtype = model.mass.dtype
        outs += [
            _model.displacement_output(model, model.suspension_rows),
            _model.velocity_output(model, model.suspension_rows),
            _model.acceleration_output(model, model.wheel_rows),
            _model.Output(jnp.zeros((1, n), dtype), jnp.zeros((1, 4), dtype),
                          jnp.zeros((1, 4), dtype)),
        ]
    return _model.Output(
        jnp.concatenate([o.c for o in outs]),
        jnp.concatenate([o.d_u for o in outs]),
        jnp.concatenate([o.d_r for o in outs]),
    )


def from_readings(y) -> Measurement:
    """Split the stacked readings of `sensor_output` (24, or 37 with the chassis sensors) into a
    `Measurement`."""
    n = jnp.shape(y)[-1]
    if n == N_MOUNT:
        return Measurement(*split(y, (4,) * len(_FIELDS)))
    if n != N_MOUNT + N_CHASSIS:
        raise ValueError(f"sensor readings of length {n}: expected {N_MOUNT} (mount sensors) or "
                         f"{N_MOUNT + N_CHASSIS} (with the chassis sensors).")
    parts = split(y, (4,) * len(_FIELDS) + CHASSIS_SIZES)
    *parts, speed = parts
    return Measurement(*parts, speed=speed[..., 0])


def measure(output: _model.Output, x, u_prev, r) -> Measurement:
    """Evaluate the sensors for plant state `x`, held motor force `u_prev` and road `r`."""
    return from_readings(output(x, u_prev, r))
