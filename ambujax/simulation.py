"""The sampled-data closed-loop simulator.

One `jax.lax.scan` over controller samples. Between samples the continuous plant — together with
the ISO 2631-1 weighting filters of the patient's pelvis (Wk) and head (Wj) accelerations, carried
as extra states — is integrated *exactly* by the matrix exponential: motor forces are held
(zero-order hold) and the road heights under the wheels are interpolated linearly between samples
(first-order hold, exact for piecewise-linear profiles). The weighted accelerations are therefore
exact functions of the continuous trajectory, not of a resampled signal.

At every sample the controller sees only the sensors (`ambujax.sensors`), returns commanded
motor forces, and the motors' smooth saturation is applied before the force is held.

Everything is differentiable end to end: `jax.grad` of any metric of the trajectory with respect
to any physical parameter, road parameter, speed or controller gain.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import comfort
from . import model as _model
from . import params as P
from . import sensors as _sensors
from ._lti import c2d
from .controllers import Controller, Passive
from .road import Road, wheel_inputs


class Trajectory(eqx.Module):
    """A simulated run, sampled at the controller rate; time along axis 0 (N samples).

    Forces and outputs at sample ``k`` are those acting on ``[t_k, t_{k+1})`` (right limits).
    """

    t: jax.Array
    """(N,) sample times (s)."""
    x: jax.Array
    """(N, 2n) plant states ``[q, q̇]`` (see `ambujax.model`)."""
    road: jax.Array
    """(N, 4) road heights under the wheels FL, FR, RL, RR (m)."""
    force_cmd: jax.Array
    """(N, 4) commanded motor forces (N)."""
    force: jax.Array
    """(N, 4) applied motor forces after saturation (N)."""
    pelvis_acc: jax.Array
    """(N,) vertical acceleration at the patient's pelvis (m/s²)."""
    head_acc: jax.Array
    """(N,) vertical acceleration at the patient's head (m/s²)."""
    pelvis_wk: jax.Array
    """(N,) pelvis acceleration weighted by Wk (m/s²)."""
    head_wj: jax.Array
    """(N,) head acceleration weighted by Wj (m/s²)."""
    comp_rot_acc: jax.Array
    """(N, 2) pitch and roll acceleration of the compartment (of the body, non-isolated)
    (rad/s²)."""
    stroke: jax.Array
    """(N, 4) AVI strokes (m)."""
    stroke_rate: jax.Array
    """(N, 4) AVI stroke rates = motor speeds (m/s)."""
    patient_disp: jax.Array
    """(N, 2) vertical displacement at the pelvis and head (m)."""
    body_disp: jax.Array
    """(N,) body heave at its CG (m)."""
    suspension: jax.Array
    """(N, 4) suspension deflections, body minus wheel (m)."""
    tyre_force: jax.Array
    """(N, 4) dynamic tyre forces (N)."""
    controller_state: object
    """The controller's internal state at every sample (its PyTree, stacked along axis 0)."""
    status: jax.Array
    """Outcome code (int32 scalar; one per element of a vmapped batch): `STATUS_OK`,
    `STATUS_NONFINITE` (a NaN or inf appeared) or `STATUS_DIVERGED` (a displacement exceeded
    `DIVERGENCE_LIMIT`: an unstable closed loop). See `status_message`."""
    dt: float = eqx.field(static=True)
    """Sample interval (s)."""
    config: str = eqx.field(static=True)


STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_DIVERGED = 2
DIVERGENCE_LIMIT = 10.0
"""Displacement (m) beyond which a run is reported as diverged: far outside any stroke or
suspension travel, where the linear model has no meaning."""
_STATUS_MESSAGES = {
    STATUS_OK: "ok",
    STATUS_NONFINITE: "non-finite values (NaN or inf) in the trajectory",
    STATUS_DIVERGED: f"diverged: a displacement exceeded {DIVERGENCE_LIMIT:g} m (unstable loop)",
}


def status_message(code) -> str:
    """Human-readable meaning of a `Trajectory.status` code (host-side)."""
    return _STATUS_MESSAGES.get(int(code), f"unknown status {int(code)}")


def _status(x, force):
    finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(force))
    n = x.shape[1] // 2
    bounded = jnp.max(jnp.abs(jnp.where(jnp.isfinite(x[:, :n]), x[:, :n], 0.0))) <= DIVERGENCE_LIMIT
    return jnp.where(finite, jnp.where(bounded, STATUS_OK, STATUS_DIVERGED),
                     STATUS_NONFINITE).astype(jnp.int32)


def saturate(force, peak, knee=0.8):
    """Smooth motor-force saturation at ±`peak` (N).

    Linear (exact) up to ``knee·peak``, then a tanh that reaches ``peak`` asymptotically; the
    function and its slope are continuous at the knee and the slope never vanishes, so
    gradients keep flowing through a saturated motor.
    """
    lin = knee * peak
    span = (1.0 - knee) * peak
    mag = jnp.abs(force)
    soft = lin + span * jnp.tanh((mag - lin) / span)
    return jnp.where(mag <= lin, force, jnp.sign(force) * soft)


def _weighting_blocks(name, dtype):
    a, b, c, d = comfort.weighting_state_space(name, dtype=dtype)
    return a, b, c, d


class _Discrete(eqx.Module):
    """The exactly discretized plant + weighting filters."""

    phi: jax.Array
    g_u: jax.Array
    g_0: jax.Array
    g_1: jax.Array
    n_plant: int = eqx.field(static=True)
    n_wk: int = eqx.field(static=True)


def _augmented_system(model, ss, pelvis: _model.Output, head: _model.Output, dtype):
    """Continuous system of the plant followed by the Wk (pelvis) and Wj (head) filters."""
    ak, bk, ck, dk = _weighting_blocks("Wk", dtype)
    aj, bj, cj, dj = _weighting_blocks("Wj", dtype)
    nx, nk, nj = ss.a.shape[0], ak.shape[0], aj.shape[0]
    n = nx + nk + nj
    a = jnp.zeros((n, n), dtype)
    a = a.at[:nx, :nx].set(ss.a)
    a = a.at[nx:nx + nk, :nx].set(bk @ pelvis.c)
    a = a.at[nx:nx + nk, nx:nx + nk].set(ak)
    a = a.at[nx + nk:, :nx].set(bj @ head.c)
    a = a.at[nx + nk:, nx + nk:].set(aj)
    b_u = jnp.concatenate([ss.b_u, bk @ pelvis.d_u, bj @ head.d_u])
    b_r = jnp.concatenate([ss.b_r, bk @ pelvis.d_r, bj @ head.d_r])
    # Weighted outputs: filter output plus the filters' (possibly zero) direct feedthrough.
    zk = jnp.zeros((1, nk), dtype)
    zj = jnp.zeros((1, nj), dtype)
    wk = _model.Output(jnp.concatenate([dk @ pelvis.c, ck, zj], axis=1), dk @ pelvis.d_u,
                       dk @ pelvis.d_r)
    wj = _model.Output(jnp.concatenate([dj @ head.c, zk, cj], axis=1), dj @ head.d_u,
                       dj @ head.d_r)
    return a, b_u, b_r, wk, wj, nk


def _cast(tree, dtype):
    def f(x):
        if eqx.is_inexact_array(x) or isinstance(x, float):
            return jnp.asarray(x, dtype)
        return x
    return jax.tree_util.tree_map(f, tree)


def simulate(
    params: P.Params,
    road: Road,
    controller: Controller | None = None,
    *,
    config: str = "isolated",
    speed=20.0 / 3.6,
    duration: float = 10.0,
    dt: float = 1e-3,
    saturation: bool = True,
    dtype=None,
    unroll: int = 8,
) -> Trajectory:
    """Simulate the ambulance over `road` under `controller`.

    **Arguments:**

    - `params`: physical parameters (`ambujax.Params`).
    - `road`: an `ambujax.road.Road` (step, Watt hump, ISO 8608, CSV profile).
    - `controller`: an `ambujax.controllers.Controller`; `Passive()` (motors off) by default.
      Only `Passive` is allowed with ``config="nonisolated"`` (there are no motors).
    - `config`: ``"isolated"`` (10 DOF) or ``"nonisolated"`` (7 DOF).
    - `speed`: vehicle speed (m/s); dynamic, so it can be swept and differentiated.
    - `duration`: simulated time (s), static (it fixes the number of samples).
    - `dt`: controller sample interval (s), static; 1 ms (1 kHz) by default.
    - `saturation`: apply the motors' smooth peak-force saturation (`saturate`).
    - `dtype`: ``jnp.float64`` (default when x64 is enabled, as ambujax does on import) or
      ``jnp.float32``; all parameters are cast to it.
    - `unroll`: scan unrolling factor (performance only).

    **Returns:** a `Trajectory` of ``N = round(duration / dt)`` samples.
    """
    controller = Passive() if controller is None else controller
    _model._check_config(config)
    if not isinstance(road, Road):
        raise TypeError(f"road must be an ambujax.road.Road, got {type(road).__name__}.")
    if not isinstance(controller, Controller):
        raise TypeError(
            f"controller must be an ambujax.controllers.Controller, got {type(controller).__name__}."
        )
    if config == "nonisolated" and not isinstance(controller, Passive):
        raise ValueError(
            f"config='nonisolated' has no AVI motors, so controller {type(controller).__name__} "
            "cannot act; use config='isolated' or the Passive controller."
        )
    dt = float(dt)
    duration = float(duration)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt = {dt} s must be a positive number of seconds (e.g. 1e-3).")
    if not (np.isfinite(duration) and duration >= dt):
        raise ValueError(f"duration = {duration} s must be at least one sample (dt = {dt} s).")
    n_steps = int(round(duration / dt))
    if not isinstance(speed, jax.core.Tracer) and np.any(~(np.asarray(speed) > 0)):
        raise ValueError(f"speed = {speed} m/s must be positive.")
    P.validate(params)

    dtype = jnp.result_type(float) if dtype is None else jnp.dtype(dtype)
    # Every number becomes an array leaf of one dtype *before* jit: a Python float left by
    # `eqx.tree_at` would otherwise be a static argument and recompile on every new value.
    params, road, controller = _cast((params, road, controller), dtype)
    speed = jnp.asarray(speed, dtype)
    return _simulate(params, road, controller, speed, config=config, n_steps=n_steps, dt=dt,
                     saturation=bool(saturation), dtype=dtype, unroll=int(unroll))


TRACE_COUNT = 0
"""How many times the simulator has been traced (compiled) in this process."""


@eqx.filter_jit
def _simulate(params, road, controller, speed, *, config, n_steps, dt, saturation, dtype,
              unroll):
    global TRACE_COUNT
    TRACE_COUNT += 1  # runs only while tracing: counts compilations (tests, benchmarks)
    model = _model.build_model(params, config)
    ss = _model.state_space(model)
    pelvis = _model.acceleration_output(model, model.patient_rows[:1])
    head = _model.acceleration_output(model, model.patient_rows[1:])
    a, b_u, b_r, wk_out, wj_out, _ = _augmented_system(model, ss, pelvis, head, dtype)
    phi, g_u, g_0, g_1 = c2d(a, b_u, b_r, jnp.asarray(dt, dtype))
    nx = ss.a.shape[0]
    sensor_out = _sensors.sensor_output(model)

    t = jnp.arange(n_steps + 1, dtype=dtype) * dt
    r = wheel_inputs(road, speed, params.geometry.wheelbase, t).astype(dtype)
    w = r[:-1] @ g_0.T + r[1:] @ g_1.T  # road's contribution to each step, (N, n)

    # Fuse the sensor readings of the next sample into the state update, so one matrix-vector
    # product per sample gives both: y[k+1] = S_x xi[k+1] + S_u u[k] + S_r r[k+1].
    n_aug = phi.shape[0]
    s_x = jnp.zeros((sensor_out.c.shape[0], n_aug), dtype).at[:, :nx].set(sensor_out.c)
    f_mat = jnp.concatenate([phi, s_x @ phi])
    g_mat = jnp.concatenate([g_u, s_x @ g_u + sensor_out.d_u])
    w_all = jnp.concatenate([w, w @ s_x.T + r[1:] @ sensor_out.d_r.T], axis=1)
    peak = params.motor.peak_force

    def body(carry, w_k):
        xi, y, cstate = carry
        meas = _sensors.Measurement(*(y[4 * i: 4 * i + 4] for i in range(6)))
        u_cmd, cstate_new = controller.step(cstate, meas, dt)
        if jnp.shape(u_cmd) != (4,):
            raise ValueError(
                f"{type(controller).__name__}.step returned a force of shape {jnp.shape(u_cmd)}; "
                "it must return one force per AVI motor, shape (4,) (FL, FR, RL, RR)."
            )
        u_cmd = jnp.asarray(u_cmd, dtype)
        u = saturate(u_cmd, peak) if saturation else u_cmd
        z = f_mat @ xi + g_mat @ u + w_k
        return (z[:n_aug], z[n_aug:], cstate_new), (xi, u_cmd, u, cstate)

    xi0 = jnp.zeros(n_aug, dtype)
    y0 = sensor_out(xi0[:nx], jnp.zeros(4, dtype), r[0])
    carry0 = (xi0, y0, controller.init())
    _, (xi, u_cmd, u, cstates) = jax.lax.scan(body, carry0, w_all, unroll=unroll)

    x = xi[:, :nx]
    rr = r[:-1]
    rot = _model.acceleration_output(model, model.comp_rotation_rows)
    return Trajectory(
        t=t[:-1],
        x=x,
        road=rr,
        force_cmd=u_cmd,
        force=u,
        pelvis_acc=pelvis(x, u, rr)[:, 0],
        head_acc=head(x, u, rr)[:, 0],
        pelvis_wk=wk_out(xi, u, rr)[:, 0],
        head_wj=wj_out(xi, u, rr)[:, 0],
        comp_rot_acc=rot(x, u, rr),
        stroke=_model.displacement_output(model, model.stroke_rows)(x, u, rr),
        stroke_rate=_model.velocity_output(model, model.stroke_rows)(x, u, rr),
        patient_disp=_model.displacement_output(model, model.patient_rows)(x, u, rr),
        body_disp=x[:, 4],
        suspension=_model.displacement_output(model, model.suspension_rows)(x, u, rr),
        tyre_force=_model.tyre_force_output(model)(x, u, rr),
        controller_state=cstates,
        status=_status(x, u),
        dt=dt,
        config=config,
    )


def ride_metrics(traj: Trajectory) -> dict:
    """Comfort and hardware metrics of a trajectory, as a dict of scalar arrays (differentiable).

    Keys: ``a_w`` (Wk-weighted r.m.s. at the pelvis, m/s²), ``a_w_head`` (Wj at the head),
    ``vdv`` (pelvis, m/s^1.75), ``mtvv`` (pelvis, τ = 1 s, m/s²), ``crest_factor``,
    ``peak_acc`` (largest |unweighted pelvis acceleration|, m/s²), ``max_stroke`` (m),
    ``max_force`` (largest |applied motor force|, N), ``max_speed`` (largest |stroke rate|, m/s),
    ``rms_force`` (largest r.m.s. motor force over the four motors, N).
    """
    dt = traj.dt
    a = traj.pelvis_wk
    return {
        "a_w": comfort.rms(a),
        "a_w_head": comfort.rms(traj.head_wj),
        "vdv": comfort.vdv(a, dt),
        "mtvv": comfort.mtvv(a, dt),
        "crest_factor": comfort.crest_factor(a),
        "peak_acc": jnp.max(jnp.abs(traj.pelvis_acc)),
        "max_stroke": jnp.max(jnp.abs(traj.stroke)),
        "max_force": jnp.max(jnp.abs(traj.force)),
        "max_speed": jnp.max(jnp.abs(traj.stroke_rate)),
        "rms_force": jnp.max(jnp.sqrt(jnp.mean(traj.force ** 2, axis=0))),
    }
