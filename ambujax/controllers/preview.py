"""Wheelbase preview: what the front axle meets, the rear meets one wheelbase later.

Both axles run on the same two tracks, so the road under the rear wheels at time t is the road
the front wheels met at ``t − L/v`` (L the wheelbase, v the speed): at 20 km/h, 0.79 s earlier.
The compartment sits closer to the rear axle, so much of what the patient feels is announced by
the front axle. A preview part uses nothing beyond the vehicle's own front axle:

**Road estimate under the front wheels** (`RoadEstimator`), from the chassis sensors
(`ambujax.sensors`: suspension deflection ``d`` = body minus wheel and its rate, wheel-hub
acceleration ``a_h``) and the body IMU at the mounts. The wheel's own equation of motion gives
the tyre's deflection,

    k_t (r − z_w) = m_w a_h − k_s d − c_s ḋ − k_ar (d_L − d_R) (± on the right wheel),

and the wheel's absolute position ``z_w`` is the integral of its velocity ``v_w = v_b − ḋ``, where
the body's velocity ``v_b`` at the wheel is the rigid-body fit of the four mount velocities.
The integral is leaky (time constant `leak`, trapezoidal), so sensor bias cannot make it drift:
``r̂ = ẑ_w + (tyre deflection)`` is the road under the front wheels, high-passed at 1/`leak`.
With ideal sensors and a long leak it is the road itself (tested against the road the simulator
drives).

**Delay line.** ``r̂`` (left and right) enters a ring buffer of the controller's state, sized at
`init` for `max_delay` seconds (the lowest speed the part supports: its wheelbase over
`max_delay`). Each tap reads the buffer at a delay of ``D_j = α_j L/v + β_j`` seconds, with the
speed ``v`` from the CAN bus (a measured signal, not a setting): *rear taps* (α = 1, β = −lead)
read the road the rear wheels will meet `lead` seconds from now (negative: met already), *front
taps* (α = 0, β = delay) the front road `delay` seconds ago. A delay that is not a whole number of
samples is interpolated linearly between its two neighbours, so a delay of whole samples is
exact at the sample level, and the taps are differentiable with respect to the speed and the
wheelbase. A tap cannot see the future of the front axle: rear leads beyond ``L/v`` read the
front estimate now.

**Feedforward.** ``F = G p`` with the taps' readings ``p`` (left and right, 2 per tap) and the
tunable gain ``G`` (4 motors × 2 n_taps, N/m), zero by default: a preview part with zero gain
changes nothing.

**Look-ahead road scanner** (optional; `ambujax.sensors.RoadScanner`, the stretch beyond the
wheelbase preview): with a scanner that reads the road `distance` ahead of the front axle, the
ring buffer holds the scanner's readings instead of the estimate — the last valid reading held
through a dropout, then high-passed at 1/`leak` like the estimate (``y_k = a y_{k−1} + x_k −
x_{k−1}``, ``a = exp(−dt/leak)``), so that the same gains see the same signal and a step in the
road gives no lasting force — and every delay grows by ``distance / v``: the same taps read the same
places on the road, and front taps may now have negative delays, reading the road the front
wheels meet that many seconds from now (up to ``distance / v``; a lead beyond it reads the
newest scan).

`WithPreview` adds the part to any controller (its force is added to the base's). Registered
as ``"sof_preview"`` and ``"sof_mrac_preview"``: the base's tunables plus ``preview_gain``;
``"sof_mrac_scan"`` is the second with a 2 m scanner (`SCANNER`) and taps that use it
(`SCAN_REAR_LEADS`, `SCAN_FRONT_LEADS`).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import params as P
from .._checks import FINITE, POSITIVE, check_range, is_traced
from ..sensors import RoadScanner
from .base import Controller
from .registry import ControllerSpec, Tunable, get, register

REAR_LEADS = tuple(round(0.75 - 0.05 * i, 2) for i in range(26))
"""Default rear taps: the road the rear wheels meet this many seconds from now (s): every
50 ms from 0.75 s ahead (nearly the wheelbase at 20 km/h, 0.79 s) to 0.5 s after, so that the
feedforward can both prepare the compartment and follow the body's response."""
FRONT_DELAYS = tuple(round(0.05 * i, 2) for i in range(7))
"""Default front taps: the road the front wheels met this many seconds ago (s): every 50 ms
from now to 0.3 s ago."""
LEAK = 1.0
"""Default time constant of the road estimate's leaky integral of the wheel velocity (s). The
estimate is the road high-passed at 1/`LEAK`: after a bump of area A (m s) it undershoots by
about A / `LEAK` (the Watt hump at 20 km/h: 0.044 m s, so 44 mm at 1 s, 15 mm at 3 s); a
constant velocity bias b becomes a constant offset b · `LEAK` (5 mm/s: 5 mm at 1 s). On
``studies/preview.toml`` 1 s did better than 3 s (objective 0.059 against 0.075 after 430
iterations, 2026-12-19): the optimized feedforward uses the high-passed road."""
MIN_SPEED = 10.0 / 3.6
"""The lowest speed (m/s) the default delay line covers (its buffer: wheelbase / this)."""
SCANNER = RoadScanner(distance=2.0, noise=0.002, dropout=0.02, burst=0.1)
"""The road scanner of ``"sof_mrac_scan"``: 2 m beyond the front axle (0.36 s at 20 km/h),
2 mm r.m.s. height noise, lost 2 % of the time in 0.1 s bursts. Assumed figures of a camera or
lidar height scan, not a datasheet's; `studies/scanner.py` rides the tuned design with other
noise, dropout and ideal readings."""
SCAN_REAR_LEADS = tuple(round(1.1 - 0.05 * i, 2) for i in range(7))
"""The scanner variant's extra rear taps (s ahead): every 50 ms from 1.1 s (the wheelbase plus
2 m at 20 km/h: 1.14 s) down to 0.8 s, beyond the wheelbase preview's 0.75 s."""
SCAN_FRONT_LEADS = tuple(round(0.05 * (i + 1), 2) for i in range(7))
"""The scanner variant's front leads (s ahead): every 50 ms from 0.05 s to 0.35 s (2 m at
20 km/h: 0.36 s)."""
GAIN_BOUND = 5e4
"""Optimizer bound on every preview gain, ±(N/m): 5 kN per 0.1 m of road."""


def _rigid_rows(x, y):
    return jnp.stack([jnp.ones_like(x), -x, y], axis=1)


class RoadEstimator(eqx.Module):
    """The road under the front wheels from the front axle's chassis sensors and the body IMU
    (module docstring). Build it with `RoadEstimator.from_params` on the nominal parameters."""

    wheel_mass: jax.Array
    """Unsprung mass per front wheel (kg)."""
    k_susp: jax.Array
    """Front suspension stiffness (N/m)."""
    c_susp: jax.Array
    """Front suspension damping (N s/m)."""
    k_antiroll: jax.Array
    """Front anti-roll stiffness (N/m)."""
    k_tyre: jax.Array
    """Front tyre stiffness (N/m)."""
    body_map: jax.Array
    """(2, 4): body velocity at the front wheels (FL, FR) from the body velocities at the four
    mounts (the rigid-body least-squares fit)."""
    leak: jax.Array
    """Time constant of the leaky integral of the wheel velocity (s)."""

    @classmethod
    def from_params(cls, params: P.Params | None = None, leak=LEAK) -> "RoadEstimator":
        params = P.Params() if params is None else params
        check_range("RoadEstimator leak", leak, POSITIVE, "s",
                    "It is the time constant of the wheel-position integral (about 1 s).")
        wx, wy = P.wheel_positions(params)
        mx, my = P.avi_mounts(params)
        fit = jnp.linalg.pinv(_rigid_rows(mx, my))  # (3, 4): z, θ, φ from the mounts
        body_map = _rigid_rows(wx[:2], wy[:2]) @ fit
        s, t = params.suspension, params.tyres
        return cls(wheel_mass=params.body.wheel_mass, k_susp=s.k_front, c_susp=s.c_front,
                   k_antiroll=s.k_antiroll_front, k_tyre=t.k_front, body_map=body_map,
                   leak=jnp.asarray(leak, float))

    def tyre_deflection(self, meas):
        """(2,) road minus wheel under FL, FR (m), from the wheel's equation of motion."""
        d, dd, a = (getattr(meas, f)[:2] for f in ("suspension", "suspension_rate",
                                                    "hub_acceleration"))
        bar = self.k_antiroll * (d[0] - d[1]) * jnp.array([1.0, -1.0], d.dtype)
        return (self.wheel_mass * a - self.k_susp * d - self.c_susp * dd - bar) / self.k_tyre

    def wheel_velocity(self, meas):
        """(2,) absolute vertical velocity of the front wheels (m/s)."""
        return self.body_map @ meas.body_velocity - meas.suspension_rate[:2]

    def step(self, state, meas, dt):
        """One sample: ``(r̂ (2,), new_state)``; the state is ``(ẑ_w, v_w)`` of the last sample."""
        z, v_prev = state
        v = self.wheel_velocity(meas)
        a = jnp.exp(-dt / self.leak)
        z = a * z + 0.5 * dt * (v + a * v_prev)
        return z + self.tyre_deflection(meas), (z, v)


def _taps(rear_leads, front_delays):
    rear = np.asarray(rear_leads, float).reshape(-1)
    front = np.asarray(front_delays, float).reshape(-1)
    alpha = np.concatenate([np.ones_like(rear), np.zeros_like(front)])
    beta = np.concatenate([-rear, front])
    return alpha, beta


class PreviewState(eqx.Module):
    """The preview part's state: the road estimate's integrator, the ring buffer of estimates
    (or of scans) (n_buf, 2), the index of the newest sample and the scanner's last valid
    reading."""

    z_wheel: jax.Array
    v_wheel: jax.Array
    buffer: jax.Array
    index: jax.Array
    road: jax.Array
    """(2,) the newest road estimate (m), FL, FR."""
    rear: jax.Array
    """(2,) the delay line read one wheelbase back: the estimate of the road under the rear
    wheels now (m), RL, RR (recorded; the taps themselves are not)."""
    held: jax.Array
    """(2,) the scanner's last valid reading (m); zeros without a scanner."""
    scan_hp: jax.Array
    """(2,) that reading high-passed at 1/leak (m): what enters the buffer; zeros without a
    scanner."""


class Preview(eqx.Module):
    """The wheelbase-preview feedforward (module docstring): road estimate, delay line, gain.

    Build it with `Preview.from_params`.
    """

    estimator: RoadEstimator
    gain: jax.Array
    """(4, 2 n_taps) feedforward gain (N/m): rows the motors FL, FR, RL, RR; columns the taps in
    order (rear taps, then front taps), left then right track in each."""
    wheelbase: jax.Array
    """The wheelbase the delays use (m): the nominal one."""
    alpha: jax.Array
    """(n_taps,) wheelbase-time factor of each tap's delay (1 rear, 0 front)."""
    beta: jax.Array
    """(n_taps,) constant part of each tap's delay (s)."""
    max_delay: float = eqx.field(static=True)
    """The longest delay the ring buffer holds (s); fixes the buffer's size."""
    scanner: RoadScanner | None = None
    """The look-ahead road scanner whose readings fill the buffer, or None (the wheelbase
    preview: the buffer holds the estimate)."""

    @classmethod
    def from_params(cls, params: P.Params | None = None, *, gain=None, rear_leads=REAR_LEADS,
                    front_delays=FRONT_DELAYS, leak=LEAK, min_speed=MIN_SPEED,
                    scanner: RoadScanner | None = None) -> "Preview":
        """The preview part designed on the nominal `params`.

        - `gain`: (4, 2 n_taps) N/m, zero by default (n_taps = len(rear_leads) +
          len(front_delays)).
        - `rear_leads` (s), `front_delays` (s): the taps (module docstring).
        - `leak`: the road estimate's integrator time constant (s).
        - `min_speed`: the lowest speed (m/s) the delay line covers; with the nominal wheelbase
          it sizes the buffer (a static setting).
        - `scanner`: a look-ahead `ambujax.sensors.RoadScanner` (module docstring), or None.
          With one, `front_delays` may be negative (leads) and the buffer also covers its
          distance at `min_speed` (the distance sizes it, so it is read here as a number).
        """
        params = P.Params() if params is None else params
        alpha, beta = _taps(rear_leads, front_delays)
        if scanner is not None and not isinstance(scanner, RoadScanner):
            raise TypeError(f"Preview scanner must be an ambujax.sensors.RoadScanner or None, "
                            f"got {type(scanner).__name__}.")
        if not np.all(np.isfinite(beta)) or (scanner is None and np.any(beta[alpha == 0] < 0)):
            raise ValueError(f"Preview front_delays = {list(front_delays)} must be finite and "
                             ">= 0 s (a front tap cannot read the road before the front axle "
                             "meets it; give the preview a RoadScanner to read ahead).")
        check_range("Preview min_speed", min_speed, POSITIVE, "m/s",
                    "It is the lowest speed the delay line covers.")
        wheelbase = params.geometry.wheelbase
        if is_traced(wheelbase):  # (a swept or tuned wheelbase) the nominal vehicle's sizes it
            with jax.ensure_compile_time_eval():
                wb = float(P.Params().geometry.wheelbase)
        else:
            wb = float(wheelbase)
        look = 0.0 if scanner is None else _concrete(scanner.distance)
        max_delay = max((wb + look) / float(min_speed) + max(0.0, float(np.max(beta))), 0.0)
        n = alpha.size
        gain = jnp.zeros((4, 2 * n)) if gain is None else jnp.asarray(gain, float)
        if jnp.shape(gain) != (4, 2 * n):
            raise ValueError(f"Preview gain has shape {jnp.shape(gain)}; with {n} taps "
                             f"({len(np.ravel(rear_leads))} rear, {len(np.ravel(front_delays))} "
                             f"front) it must be (4, {2 * n}).")
        return cls(estimator=RoadEstimator.from_params(params, leak), gain=gain,
                   wheelbase=jnp.asarray(wheelbase, float), alpha=jnp.asarray(alpha),
                   beta=jnp.asarray(beta), max_delay=max_delay, scanner=scanner)

    def buffer_size(self, dt) -> int:
        """Samples the ring buffer holds at sample interval `dt` (s)."""
        return int(np.ceil(self.max_delay / dt)) + 2

    @property
    def look_ahead(self):
        """How far ahead of the front axle the buffer's newest entry lies (m): the scanner's
        distance, 0 without one."""
        return jnp.zeros(()) if self.scanner is None else self.scanner.distance

    def delays(self, speed):
        """(n_taps,) each tap's delay (s) at `speed` (m/s), before clipping to the buffer."""
        return (self.alpha * self.wheelbase + self.look_ahead) / speed + self.beta

    def check_speed(self, speed):
        """On a concrete `speed` (m/s): `ValueError` if the buffer cannot hold the rear taps'
        delay (naming the lowest speed it covers)."""
        if is_traced((speed, self.alpha, self.beta, self.wheelbase, self.look_ahead)):
            return
        longest = float(np.max(np.asarray(self.delays(float(speed)))))
        if longest > self.max_delay + 1e-12:
            low = (float(self.wheelbase) + float(self.look_ahead)) / (
                self.max_delay - float(np.max(np.where(np.asarray(self.alpha) > 0,
                                                       np.asarray(self.beta), -np.inf))))
            raise ValueError(
                f"speed = {float(speed):.4g} m/s is below the lowest speed the preview's delay "
                f"line covers ({low:.4g} m/s: at this speed its taps need a {longest:.3f} s "
                f"delay, the buffer holds {self.max_delay:.3f} s); build the preview with a "
                "lower min_speed.")

    def init(self, dt):
        dtype = self.gain.dtype
        z2 = jnp.zeros(2, dtype)
        return PreviewState(z_wheel=z2, v_wheel=z2,
                            buffer=jnp.zeros((self.buffer_size(dt), 2), dtype),
                            index=jnp.zeros((), int), road=z2, rear=z2, held=z2, scan_hp=z2)

    def step(self, state: PreviewState, meas, dt):
        if meas.speed is None:
            raise ValueError("the preview reads the chassis sensors, but the measurement has "
                             "none: run it through a controller with chassis_sensors = True "
                             "(WithPreview).")
        if self.scanner is None:
            road, (z, v) = self.estimator.step((state.z_wheel, state.v_wheel), meas, dt)
            held, hp = state.held, state.scan_hp
        else:
            if meas.scan is None:
                raise ValueError("the preview reads a road scanner, but the measurement has no "
                                 "scan: run it through WithPreview (its road_scanner).")
            z, v = state.z_wheel, state.v_wheel
            held = jnp.where(meas.scan_valid > 0.5, meas.scan, state.held)
            road = hp = (jnp.exp(-dt / self.estimator.leak) * state.scan_hp
                         + held - state.held)
        n = state.buffer.shape[0]
        k = (state.index + 1) % n
        buffer = jax.lax.dynamic_update_slice(state.buffer, road[None, :],
                                              (k, jnp.zeros((), k.dtype)))
        speed = jnp.maximum(meas.speed, 1e-3)
        # The taps' delays, and the rear wheels' road now (recorded).
        delays = jnp.concatenate([self.delays(speed),
                                  ((self.wheelbase + self.look_ahead) / speed)[None]])
        d = jnp.clip(delays / dt, 0.0, n - 2.0)
        i0 = jax.lax.stop_gradient(jnp.floor(d))
        f = (d - i0)[:, None]
        i0 = i0.astype(k.dtype)
        read = (1.0 - f) * buffer[(k - i0) % n] + f * buffer[(k - i0 - 1) % n]
        force = self.gain @ read[:-1].reshape(-1)
        return force, PreviewState(z_wheel=z, v_wheel=v, buffer=buffer, index=k, road=road,
                                   rear=read[-1], held=held, scan_hp=hp)

    def record(self, state: PreviewState):
        """The buffer's newest entry (the front road estimate, or the high-passed scan) and its
        reading one wheelbase (and the look-ahead) back: the rear road now, at each sample (not the
        buffer, not the taps)."""
        return dict(road=state.road, rear=state.rear)


class WithPreview(Controller):
    """A controller with a wheelbase-preview feedforward added to its force."""

    chassis_sensors: ClassVar[bool] = True

    base: Controller
    preview: Preview

    def init(self, dt):
        return (self.base.init(dt), self.preview.init(dt))

    def step(self, state, meas, dt):
        f_b, s_b = self.base.step(state[0], meas, dt)
        f_p, s_p = self.preview.step(state[1], meas, dt)
        return f_b + f_p, (s_b, s_p)

    def record(self, state):
        return (self.base.record(state[0]), self.preview.record(state[1]))

    @property
    def road_scanner(self):
        """The preview's look-ahead scanner (the simulator adds its readings), or None."""
        return self.preview.scanner

    def check_ride(self, params, speed):
        """Concrete checks before a ride (called by the simulator's validation)."""
        self.preview.check_speed(speed)


def _preview_tunables(n_taps):
    units = "N/m"
    return (Tunable("preview_gain", np.zeros((4, 2 * n_taps)), -GAIN_BOUND, GAIN_BOUND,
                    "linear", units, "wheelbase-preview gain (motors x taps, left/right)",
                    FINITE),
            Tunable("preview_leak", LEAK, 0.3, 30.0, "log", "s",
                    "road estimate's integrator time constant", POSITIVE,
                    in_space=False))


def register_preview(base_name: str, *, name: str | None = None, rear_leads=REAR_LEADS,
                     front_delays=FRONT_DELAYS, min_speed=MIN_SPEED,
                     scanner: RoadScanner | None = None):
    """Register ``"<base>_preview"``: the registered controller `base_name` with a preview
    part (taps `rear_leads`, `front_delays`; `min_speed`; a look-ahead `scanner` or none). Its
    tunables are the base's plus ``preview_gain`` (4, 2 n_taps; a design variable) and
    ``preview_leak`` (s; `LEAK` unless a design promotes it; with a scanner, the time constant
    of the scan's high-pass)."""
    base = get(base_name)
    n_taps = len(rear_leads) + len(front_delays)
    names = {t.name for t in base.tunables}

    def build(params, *, preview_gain, preview_leak, **settings):
        inner = base.build(params, **{k: v for k, v in settings.items() if k in names})
        return WithPreview(inner, Preview.from_params(
            params, gain=preview_gain, rear_leads=rear_leads, front_delays=front_delays,
            leak=preview_leak, min_speed=min_speed, scanner=scanner))

    what = ("a wheelbase-preview feedforward from the front axle's road estimate"
            if scanner is None else
            f"a preview feedforward from a road scanner {float(scanner.distance):g} m ahead of "
            "the front axle")
    return register(ControllerSpec(
        name=name or f"{base_name}_preview", cls=WithPreview, build=build,
        tunables=base.tunables + _preview_tunables(n_taps), summary=f"{base.summary}, with {what}"))


def _concrete(x) -> float:
    if is_traced(x):
        raise ValueError("the road scanner's distance sizes the preview's buffer: give it as a "
                         "number when the preview is built (vmap over the other settings).")
    return float(x)


SOF_PREVIEW = register_preview("sof")
SOF_MRAC_PREVIEW = register_preview("sof_mrac")
SOF_MRAC_SCAN = register_preview(
    "sof_mrac", name="sof_mrac_scan", rear_leads=REAR_LEADS + SCAN_REAR_LEADS,
    front_delays=FRONT_DELAYS + tuple(-x for x in SCAN_FRONT_LEADS), scanner=SCANNER)
"""The output feedback with its MRAC augmentation and a preview from the 2 m road scanner
`SCANNER`: the wheelbase preview's 33 taps, then 7 more rear taps (0.8–1.1 s ahead), then 7
front leads (0.05–0.35 s ahead): 47 taps, a (4, 94) gain."""
