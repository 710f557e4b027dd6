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
  not pay for them in the loop;
* a **road scanner** (3 readings), given only to controllers with a ``road_scanner``
  (`RoadScanner`; the look-ahead preview): the road height on the two tracks a set distance
  ahead of the front axle, as a production active suspension's camera or lidar measures it,
  with its noise and its dropouts, and a flag that says whether the reading is valid. It needs
  the chassis sensors (its readings come after theirs).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import model as _model
from ._checks import NONNEGATIVE, POSITIVE, Range, check_range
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
    scan: jax.Array | None = None
    """(2,) road height ahead of the front axle on the left and right track (m), from the road
    scanner (`RoadScanner`); 0 while the reading is lost."""
    scan_valid: jax.Array | None = None
    """Whether the scanner's reading is valid: 1.0, or 0.0 during a dropout (a scalar)."""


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
N_SCAN = 3
"""Readings of the road scanner: left and right height, and the validity flag."""
DROPOUT = Range(low=0.0, high=1.0, high_open=True)
"""The allowed dropout fraction of a road scanner: [0, 1)."""


class RoadScanner(eqx.Module):
    """A look-ahead road sensor: the road height `distance` ahead of the front axle.

    Production active suspensions with road scanning (a stereo camera or a lidar behind the
    windscreen) measure the profile of both wheel tracks some metres ahead. Here the reading at
    time t is the road on the left and right track at ``s_front(t) + distance`` (the front
    axle's position plus the look-ahead), with

    - white noise of standard deviation `noise` (m) on each track, seeded by `seed`;
    - **dropouts** (spray, dust, low sun, a vehicle in front): the reading is lost in bursts
      — a two-state Markov chain per sample that spends the fraction `dropout` of the time lost,
      in bursts of mean length `burst` (s). While it is lost the readings are 0 and the validity
      flag is 0; what to do then is the controller's business (the preview part holds the last
      valid reading).

    All four settings are dynamic (they can be swept and vmapped); the dropout pattern is drawn
    from the seed and does not depend smoothly on `dropout` (its derivative there is zero).
    """

    distance: jax.Array = eqx.field(converter=lambda x: jnp.asarray(x, float))
    """Look-ahead beyond the front axle (m)."""
    noise: jax.Array = eqx.field(converter=lambda x: jnp.asarray(x, float), default=0.0)
    """Standard deviation of the height noise on each track (m)."""
    dropout: jax.Array = eqx.field(converter=lambda x: jnp.asarray(x, float), default=0.0)
    """Fraction of the time the reading is lost (0 to < 1)."""
    burst: jax.Array = eqx.field(converter=lambda x: jnp.asarray(x, float), default=0.1)
    """Mean length of one dropout (s)."""
    seed: int = eqx.field(static=True, default=0)

    def __check_init__(self):
        for name in ("distance", "noise", "dropout", "burst"):
            if jnp.ndim(getattr(self, name)) != 0:
                raise ValueError(f"RoadScanner.{name} has shape "
                                 f"{jnp.shape(getattr(self, name))}; it must be a scalar.")
        check_range("RoadScanner.distance", self.distance, NONNEGATIVE, "m",
                    "It is how far ahead of the front axle the scanner reads the road.")
        check_range("RoadScanner.noise", self.noise, NONNEGATIVE, "m",
                    "It is the standard deviation of the height noise.")
        check_range("RoadScanner.dropout", self.dropout, DROPOUT, "",
                    "It is the fraction of the time the reading is lost (0: never).")
        check_range("RoadScanner.burst", self.burst, POSITIVE, "s",
                    "It is the mean length of one dropout.")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"RoadScanner.seed = {self.seed!r} must be a whole number.")

    def lost(self, n, dt, dtype):
        """(n,) 1.0 where the reading of sample k is lost, else 0.0: the two-state chain
        (class docstring), started from its stationary distribution."""
        u = jax.random.uniform(jax.random.PRNGKey(self.seed), (n,), dtype)
        leave = jnp.minimum(jnp.asarray(dt, dtype) / self.burst, 1.0)  # lost -> valid
        # Stationary fraction lost = enter / (enter + leave).
        enter = jnp.minimum(leave * self.dropout / (1.0 - self.dropout), 1.0)

        def step(lost, u_k):
            nxt = jnp.where(lost > 0.5, u_k >= leave, u_k < enter).astype(dtype)
            return nxt, nxt

        first = (u[0] < self.dropout).astype(dtype)
        _, rest = jax.lax.scan(step, first, u[1:])
        return jnp.concatenate([first[None], rest])

    def readings(self, road, speed, t, dt):
        """(len(t), 3) the scanner's readings at times `t` (s) on `road` at `speed` (m/s): the
        left and right height (m) and the validity flag."""
        dtype = t.dtype
        z = road.profile(speed * t + self.distance).astype(dtype)  # (n, 2)
        white = jax.random.normal(jax.random.fold_in(jax.random.PRNGKey(self.seed), 1),
                                  z.shape, dtype)
        valid = 1.0 - self.lost(t.shape[0], dt, dtype)
        return jnp.concatenate([valid[:, None] * (z + self.noise * white), valid[:, None]],
                               axis=1)


def scanner_of(controller) -> RoadScanner | None:
    """The road scanner `controller` reads (its ``road_scanner``), or None."""
    return getattr(controller, "road_scanner", None)


def wants_chassis(controller) -> bool:
    """Whether `controller` reads the chassis sensors (its class attribute
    ``chassis_sensors``)."""
    return bool(getattr(type(controller), "chassis_sensors", False))


def sensor_output(model: _model.Model, chassis: bool = False,
                  scan: bool = False) -> _model.Output:
    """The stacked linear output of the sensors, in the order of `Measurement`: the 24 mount
    readings, with `chassis` the 13 chassis readings after them (the speed's row is zero:
    the speed is not a function of the plant state; the simulator adds it), and with `scan`
    the road scanner's 3 (zero rows: the simulator adds the readings)."""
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
    if scan:
        if not chassis:
            raise ValueError("the road scanner's readings come after the chassis sensors: "
                             "give chassis = True with scan = True.")
        n, dtype = model.n_states, model.mass.dtype
        outs.append(_model.Output(jnp.zeros((N_SCAN, n), dtype), jnp.zeros((N_SCAN, 4), dtype),
                                  jnp.zeros((N_SCAN, 4), dtype)))
    return _model.Output(
        jnp.concatenate([o.c for o in outs]),
        jnp.concatenate([o.d_u for o in outs]),
        jnp.concatenate([o.d_r for o in outs]),
    )


def from_readings(y) -> Measurement:
    """Split the stacked readings of `sensor_output` (24; 37 with the chassis sensors; 40 with
    the road scanner too) into a `Measurement`."""
    n = jnp.shape(y)[-1]
    if n == N_MOUNT:
        return Measurement(*split(y, (4,) * len(_FIELDS)))
    full = N_MOUNT + N_CHASSIS
    if n not in (full, full + N_SCAN):
        raise ValueError(f"sensor readings of length {n}: expected {N_MOUNT} (mount sensors), "
                         f"{full} (with the chassis sensors) or {full + N_SCAN} (and the road "
                         "scanner).")
    scan = {}
    if n == full + N_SCAN:
        y, s = y[..., :full], y[..., full:]
        scan = dict(scan=s[..., :2], scan_valid=s[..., 2])
    parts = split(y, (4,) * len(_FIELDS) + CHASSIS_SIZES)
    *parts, speed = parts
    return Measurement(*parts, speed=speed[..., 0], **scan)


def mount_readings(meas: Measurement):
    """The 24 mount readings of `meas`, stacked in the order of `sensor_output` (the inverse of
    `from_readings` on them)."""
    return jnp.concatenate([getattr(meas, f) for f in _FIELDS], axis=-1)


def readout(n_rows, dtype=float, **blocks):
    """A (n_rows, 24) matrix on the mount readings from its column blocks: ``field=(n_rows, 4)``
    for the `MOUNT_FIELDS` it reads (the others zero); for a `ambujax.controllers.FrontEnd`."""
    unknown = set(blocks) - set(_FIELDS)
    if unknown:
        raise ValueError(f"readout: unknown sensor field(s) {sorted(unknown)}; the mount "
                         f"sensors are {', '.join(_FIELDS)}.")
    return jnp.concatenate([jnp.asarray(blocks[f], dtype) if f in blocks
                            else jnp.zeros((n_rows, 4), dtype) for f in _FIELDS], axis=1)


def measure(output: _model.Output, x, u_prev, r) -> Measurement:
    """Evaluate the sensors for plant state `x`, held motor force `u_prev` and road `r`."""
    return from_readings(output(x, u_prev, r))
