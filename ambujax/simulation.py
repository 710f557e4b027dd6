"""The sampled-data closed-loop simulator.

One `jax.lax.scan` over controller samples. Between samples the continuous plant is integrated
*exactly* by the matrix exponential: motor forces are held (zero-order hold) and the road heights
under the wheels are interpolated linearly between samples (first-order hold, exact for
piecewise-linear profiles).

The ISO 2631-1 weighting filters of the patient's pelvis (Wk) and head (Wj) accelerations are
part of the same exact discretization — the plant followed by the filters is one continuous
system, discretized as a whole — so the weighted accelerations are exact functions of the
continuous trajectory, not of a resampled signal. They do not feed back, so they are not stepped
inside the loop: the loop carries only the plant, and after it the filters' states follow from the
recorded plant trajectory by the same exact recurrence, regrouped into nested blocks of samples
(`_filter_outputs`: its constants depend only on the sample interval). This keeps the loop's
matrix-vector product at 44 × 20 instead of 58 × 34.

At every sample the controller sees only the sensors (`ambujax.sensors`), returns commanded
motor forces, and the motors' smooth saturation is applied before the force is held. A passive
ride reads no sensors, so its loop steps the plant state alone (20 × 20, `_reads_sensors`).

**Folded front ends.** A controller whose input first passes through fixed linear maps and
linear filters (a static output feedback, the MRAC's modal transform, reference model and
error) declares them as a `ambujax.controllers.FrontEnd`; the simulator stacks them under the
plant's step matrix (`_fold`), so one product per sample gives the next plant state, the
controller's next linear state and everything linear it reads, and only the controller's
nonlinear part runs as its own operations (on a CPU each operation of the loop costs a dispatch,
more than its arithmetic). The ride is the same as with the controller's `step` on the readings,
to rounding.

Everything is differentiable end to end: `jax.grad` of any metric of the trajectory with respect
to any physical parameter, road parameter, speed or controller gain.

**Reverse mode only.** The loop has its own reverse-mode rule (`_plant_loop`). Differentiated
generically, its backward pass would add the outer products ``λ_k ξ_kᵀ`` into the gradient of the
constant 44 × 20 step matrix at every sample, and would read and add zeros for every output that
the differentiated metric does not use (the recorded controller states, typically). The rule
linearizes the scan with the step matrices held constant, transposes only the outputs that
receive a cotangent, and forms the step matrices' gradients after the loop as two matrix
products of the stacked cotangents and states. The motors' saturation (`_saturate`) and
the vector cuts (`ambujax._ops.split`) have reverse-mode rules too. Reverse mode (`jax.grad`,
`jax.vjp`, `jax.jacrev`, and reverse over reverse) works through `simulate`; forward mode
(`jax.jvp`, `jax.jacfwd`) does not (JAX refuses it for functions with custom VJPs).
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import comfort
from . import model as _model
from . import params as P
from . import sensors as _sensors
from . import validation as _validation
from . import _linalg
from . import _xla
from ._checks import FINITE, NONNEGATIVE, POSITIVE, check_range
from ._checks import choice as _choice
from ._checks import integer as _integer
from ._lti import c2d
from ._ops import split as _split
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
    """The controller's internal state after processing each sample (its PyTree, stacked along
    axis 0): entry k holds what the controller computed at sample k."""
    status: jax.Array
    """Outcome code (int32 scalar; one per element of a vmapped batch): `STATUS_OK`,
    `STATUS_NONFINITE` (a NaN or inf appeared), `STATUS_DIVERGED` (a displacement exceeded
    `DIVERGENCE_LIMIT`: an unstable closed loop), `STATUS_UNEXCITED` (nothing moved: the ride
    has nothing to measure), `STATUS_INVALID` or `STATUS_COARSE_DT` (traced parameters broke a
    rule of the validation layer). See `status_message`, `status_word`."""
    dt: float = eqx.field(static=True)
    """Sample interval (s)."""
    config: str = eqx.field(static=True)


STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_DIVERGED = 2
STATUS_INVALID = 3
STATUS_COARSE_DT = 4
STATUS_UNEXCITED = 5
DIVERGENCE_LIMIT = 10.0
"""Displacement (m) beyond which a run is reported as diverged: far outside any stroke or
suspension travel, where the linear model has no meaning."""
_STATUS_MESSAGES = {
    STATUS_OK: "ok",
    STATUS_NONFINITE: "non-finite values (NaN or inf) in the trajectory",
    STATUS_DIVERGED: f"diverged: a displacement exceeded {DIVERGENCE_LIMIT:g} m (unstable loop)",
    STATUS_INVALID: ("invalid parameters: a value (only known inside jit/vmap/grad) breaks a rule "
                     "of ambujax.params.validate; validate the concrete values to see which"),
    STATUS_COARSE_DT: ("dt too coarse for the fastest mode of these parameters (the dt rule of "
                       "ambujax.validation; known only inside jit/vmap/grad)"),
    STATUS_UNEXCITED: ("nothing to measure: the vehicle stayed at rest for the whole ride (no "
                       "road feature, load change or sensor noise reached it: a feature beyond "
                       "the ride's distance, a flat profile); lengthen the ride or move the "
                       "feature closer"),
}
STATUS_CODES = tuple(_STATUS_MESSAGES)
"""Every outcome code a `Trajectory.status` can hold."""
STATUS_WORDS = {STATUS_OK: "ok", STATUS_NONFINITE: "nonfinite", STATUS_DIVERGED: "diverged",
                STATUS_INVALID: "invalid", STATUS_COARSE_DT: "coarse_dt",
                STATUS_UNEXCITED: "unexcited"}
"""One word per outcome code (JSON ``status`` fields, NetCDF ``flag_meanings``)."""


def status_message(code) -> str:
    """Human-readable meaning of a `Trajectory.status` code (host-side)."""
    return _STATUS_MESSAGES.get(int(code), f"unknown status {int(code)}")


def status_word(code) -> str:
    """The one-word name of a `Trajectory.status` code (host-side): ``"ok"``, ``"nonfinite"``,
    ``"diverged"``, ``"unexcited"``, ``"invalid"`` or ``"coarse_dt"``."""
    return STATUS_WORDS.get(int(code), f"unknown_{int(code)}")


def _status(x, force, valid, fine_dt):
    """The outcome code: the first of invalid parameters, a dt too coarse, non-finite values,
    divergence that applies, a vehicle that never left its rest state (every state exactly 0 at
    every sample: the plant starts at rest in equilibrium, and only an input moves it), else
    ok."""
    finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(force))
    n = x.shape[1] // 2
    bounded = jnp.max(jnp.abs(jnp.where(jnp.isfinite(x[:, :n]), x[:, :n], 0.0))) <= DIVERGENCE_LIMIT
    moved = jnp.any(x != 0)
    code = jnp.where(bounded, jnp.where(moved, STATUS_OK, STATUS_UNEXCITED), STATUS_DIVERGED)
    code = jnp.where(finite, code, STATUS_NONFINITE)
    code = jnp.where(fine_dt, code, STATUS_COARSE_DT)
    return jnp.where(valid, code, STATUS_INVALID).astype(jnp.int32)


def saturate(force, peak, knee=0.8):
    """Smooth motor-force saturation at ±`peak` (N).

    Linear (exact) up to ``knee·peak``, then a tanh that reaches ``peak`` asymptotically; the
    function and its slope are continuous at the knee and the slope never vanishes, so
    gradients keep flowing through a saturated motor.
    """
    return _saturate_parts(force, peak, knee)[0]


def _saturate_parts(force, peak, knee=0.8):
    """`saturate` and its partial derivatives with respect to `force` and `peak` (the one
    formula: `saturate` returns its value, `_saturate`'s reverse-mode rule keeps the rest)."""
    lin = knee * peak
    span = (1.0 - knee) * peak
    mag = jnp.abs(force)
    w = (mag - lin) * (1.0 / span)  # a product fuses; 1 / span is a loop constant
    t = jnp.tanh(w)
    sgn = jnp.sign(force)
    linear = mag <= lin
    s2 = 1.0 - t * t
    out = jnp.where(linear, force, sgn * (lin + span * t))
    d_force = jnp.where(linear, 1.0, s2)
    # d/dpeak of sgn (lin + span tanh w), with lin, span ∝ peak and w = (mag − lin) / span.
    d_peak = jnp.where(linear, 0.0,
                       sgn * (knee + (1.0 - knee) * t - s2 * (knee + (1.0 - knee) * w)))
    return out, (d_force, d_peak)


@jax.custom_vjp
def _saturate(force, peak):
    """`saturate` (knee 0.8) as the simulator's loop applies it, with its reverse-mode rule
    written out: the forward pass keeps the two partial derivatives, so the backward pass is
    two products (instead of re-running the tanh branch)."""
    return _saturate_parts(force, peak)[0]


def _saturate_fwd(force, peak):
    out, (d_force, d_peak) = _saturate_parts(force, peak)
    return out, (d_force, d_peak, peak)


def _saturate_bwd(res, g):
    d_force, d_peak, peak = res
    g_peak = g * d_peak
    if jnp.ndim(peak) == 0:
        g_peak = jnp.sum(g_peak)
    return g * d_force, g_peak


_saturate.defvjp(_saturate_fwd, _saturate_bwd)


def _augmented_system(model, ss, pelvis: _model.Output, head: _model.Output, dtype):
    """Continuous system of the plant followed by the Wk (pelvis) and Wj (head) filters."""
    ak, bk, ck, dk = comfort.weighting_state_space("Wk", dtype=dtype)
    aj, bj, cj, dj = comfort.weighting_state_space("Wj", dtype=dtype)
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
    return a, b_u, b_r, wk, wj


def _cast(tree, dtype):
    dtype = jnp.dtype(dtype)

    def f(x):
        if isinstance(x, jax.Array) and x.dtype == dtype and not jax.typeof(x).weak_type:
            return x  # already cast: no conversion to dispatch (per leaf, on every call)
        if eqx.is_inexact_array(x) or isinstance(x, float):
            return jnp.asarray(x, dtype)
        return x
    return jax.tree_util.tree_map(f, tree)


SAVE = ("trajectory", "metrics")
"""What `simulate` can return (its `save`): the whole `Trajectory`, or its `ride_metrics`."""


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
    load_change: "LoadChange | LoadSchedule | None" = None,
    noise: "SensorNoise | None" = None,
    remat: bool = False,
    allow_coarse_dt: bool = False,
    feedforward=None,
    save: str = "trajectory",
) -> "Trajectory | dict":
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
    - `dtype`: ``jnp.float64`` (the default when JAX's 64-bit mode is on, `ambujax.use_float64`) or
      ``jnp.float32``; all parameters are cast to it.
    - `unroll`: scan unrolling factor (performance only).
    - `load_change`: a `LoadChange` (a payload joins the compartment during the ride) or a
      `LoadSchedule` (payloads join, leave and move at several times).
    - `noise`: a `SensorNoise` — white noise and bias on the sensors the controller reads.
    - `remat`: rematerialize each step in the backward pass (`jax.checkpoint` on the scan body):
      reverse-mode gradients then store only the per-step carry, not the step's intermediates.
    - `allow_coarse_dt`: run a `dt` that breaks the dt rule (`ambujax.validation`) with a
      `CoarseSampleWarning` instead of refusing it.
    - `feedforward`: an (N, 4) array of forces (N), added to the controller's command at each
      sample (before the saturation): an open-loop force schedule, e.g. the non-causal bound
      of `ambujax.analysis.bound`. Dynamic and differentiable; None: no feedforward.
    - `save`: what comes back (`SAVE`): ``"trajectory"``, every signal at every sample; or
      ``"metrics"``, the ride's `ride_metrics` alone, computed in the same compiled program,
      which then forms only what they read (no trajectory arrays, no recorded controller
      state, none of the outputs the metrics do not use): the faster way to score a ride.

    Every argument is checked before anything is compiled (`ambujax.validation.check_ride`):
    a bad value raises `ValueError` (or `TypeError`) naming it. Parameters that are traced
    (inside `jax.jit`, `jax.vmap`, `jax.grad`) are checked inside the compiled program instead:
    a ride whose parameters break a rule, or break the dt rule, comes back failed
    (`STATUS_INVALID`, `STATUS_COARSE_DT`).

    **Returns:** a `Trajectory` of ``N = round(duration / dt)`` samples (check its `status`:
    `ride_metrics` of a failed ride are NaN); with ``save="metrics"``, the dict of
    `ride_metrics` (NaN for a failed ride).
    """
    controller = Passive() if controller is None else controller
    save = _choice("save", save, SAVE)
    # Everything is checked on concrete values before anything is compiled (the validation layer).
    duration, dt = _validation.check_ride(params, road, controller, config=config, speed=speed,
                                          duration=duration, dt=dt, load_change=load_change,
                                          noise=noise, allow_coarse_dt=allow_coarse_dt,
                                          feedforward=feedforward)
    n_steps = int(round(duration / dt))
    unroll = _integer("unroll", unroll, low=1)
    if dtype is not None and _float_dtype(dtype) is None:
        raise ValueError(f"dtype = {dtype!r} must be float32 or float64 (or None: the default "
                         "float type).")

    dtype = jnp.result_type(float) if dtype is None else jnp.dtype(dtype)
    # Every number becomes an array leaf of one dtype *before* jit: a Python float left by
    # `eqx.tree_at` would otherwise be a static argument and recompile on every new value.
    params, road, controller = _cast((params, road, controller), dtype)
    speed = jnp.asarray(speed, dtype)
    load_change, noise = _cast((load_change, noise), dtype)
    feedforward = None if feedforward is None else jnp.asarray(feedforward, dtype)
    return _simulate(params, road, controller, speed, load_change, noise, feedforward,
                     config=config, fold=bool(_FOLD_FRONT_END),
                     n_steps=n_steps, dt=dt, saturation=bool(saturation), dtype=dtype,
                     unroll=int(unroll), remat=bool(remat), adjoint=bool(_LOOP_ADJOINT),
                     check_dt=not allow_coarse_dt, metrics=save == "metrics")




class _Segment(eqx.Module):
    """One time-invariant stretch of the ride: its model, exact discretization and outputs.

    The discretization is that of the plant followed by the Wk/Wj filters (one augmented
    system); the loop uses its plant block, the filters' rows are kept for `_filter_outputs`.
    """

    model: _model.Model
    f_mat: jax.Array  # (nx + ny, nx): next plant state and next sensor readings from the state
    g_mat: jax.Array  # (nx + ny, 4): ... from the held motor forces
    g_0: jax.Array  # (nx, 4) FOH road weights at the start of the step
    g_1: jax.Array  # (nx, 4) ... at the end of the step
    const: jax.Array  # (nx + ny,) per-step contribution of a constant force (0 if none)
    s_x: jax.Array  # (ny, nx) sensors from the state (ny = 24; 37 with the chassis sensors;
    #                 40 with the road scanner too)
    sensors: _model.Output
    sensor_offset: jax.Array  # (ny,) constant sensor offset from the constant force
    outputs: dict  # name -> (Output, constant offset) on the plant state
    filt_x: jax.Array  # (nf, nx) filter states' next value from the plant state
    filt_u: jax.Array  # (nf, 4) ... from the held motor forces
    filt_r0: jax.Array  # (nf, 4) ... from the road at the start of the step
    filt_r1: jax.Array  # (nf, 4) ... at its end
    filt_c: jax.Array  # (nf,) ... from the constant force
    weighted: dict  # name -> Output of the plant *feedthrough* of the weighted acceleration

    @property
    def n_plant(self):
        return self.model.n_states

    @property
    def filter_rows(self):
        """(nf, nx + 12) the filters' drive from ``[ξ_k, u_k, r_k, r_{k+1}]`` (`filter_drive`)."""
        return jnp.concatenate([self.filt_x, self.filt_u, self.filt_r0, self.filt_r1], axis=1)

    def filter_drive(self, x, u, r0, r1):
        """Input of the filters' recurrence ``ξ_{k+1} = Φ_f ξ_k + d_k`` over a stretch of
        samples (time along axis 0)."""
        return (jnp.concatenate([x, u, r0, r1], axis=-1) @ self.filter_rows.T
                + self.filt_c[None, :])


def _acc_offset(model, rows, force):
    """Constant acceleration of `rows` caused by the constant generalized force `force`."""
    return rows @ _linalg.solve(model.mass, force)


def _segment(params, config, dt, dtype, k_air=None, force=None, chassis=False,
             scan=False) -> _Segment:
    model = _model.build_model(params, config, air_spring_stiffness=k_air)
    n = model.n_dof
    force = jnp.zeros(n, dtype) if force is None else force
    ss = _model.state_space(model)
    pelvis = _model.acceleration_output(model, model.patient_rows[:1])
    head = _model.acceleration_output(model, model.patient_rows[1:])
    a, b_u, b_r, wk_out, wj_out = _augmented_system(model, ss, pelvis, head, dtype)
    nx = ss.a.shape[0]
    # The constant force as one more held input (always 1): plant velocities and filter inputs.
    m_inv_f = _linalg.solve(model.mass, force)
    off_p = _acc_offset(model, model.patient_rows[:1], force)
    off_h = _acc_offset(model, model.patient_rows[1:], force)
    _, bk, _, _ = comfort.weighting_state_space("Wk", dtype=dtype)
    _, bj, _, _ = comfort.weighting_state_space("Wj", dtype=dtype)
    b_c = jnp.concatenate([jnp.zeros(n, dtype), m_inv_f, bk @ off_p, bj @ off_h])[:, None]
    phi, g_uc, g_0, g_1 = c2d(a, jnp.concatenate([b_u, b_c], axis=1), b_r,
                              jnp.asarray(dt, dtype))
    g_u, g_c = g_uc[:, :4], g_uc[:, 4]
    sensor_out = _sensors.sensor_output(model, chassis, scan)
    sensor_offset = jnp.concatenate([
        jnp.zeros(16, dtype), _acc_offset(model, model.comp_mount_rows, force),
        _acc_offset(model, model.body_mount_rows, force)] + ([
            jnp.zeros(8, dtype), _acc_offset(model, model.wheel_rows, force),
            jnp.zeros(1, dtype)] if chassis else [])
        + ([jnp.zeros(_sensors.N_SCAN, dtype)] if scan else []))
    s_x = sensor_out.c
    phi_p, g_up, g_cp = phi[:nx, :nx], g_u[:nx], g_c[:nx]
    f_mat = jnp.concatenate([phi_p, s_x @ phi_p])
    g_mat = jnp.concatenate([g_up, s_x @ g_up + sensor_out.d_u])
    const = jnp.concatenate([g_cp, s_x @ g_cp])
    zero = jnp.zeros((), dtype)
    outputs = {
        "pelvis_acc": (pelvis, off_p[0]),
        "head_acc": (head, off_h[0]),
        "comp_rot_acc": (_model.acceleration_output(model, model.comp_rotation_rows),
                         _acc_offset(model, model.comp_rotation_rows, force)),
        "stroke": (_model.displacement_output(model, model.stroke_rows), zero),
        "stroke_rate": (_model.velocity_output(model, model.stroke_rows), zero),
        "patient_disp": (_model.displacement_output(model, model.patient_rows), zero),
        "suspension": (_model.displacement_output(model, model.suspension_rows), zero),
        "tyre_force": (_model.tyre_force_output(model), zero),
    }
    feed = {name: _model.Output(o.c[:, :nx], o.d_u, o.d_r)
            for name, o in (("pelvis_wk", wk_out), ("head_wj", wj_out))}
    return _Segment(model=model, f_mat=f_mat, g_mat=g_mat, g_0=g_0[:nx], g_1=g_1[:nx],
                    const=const, s_x=s_x, sensors=sensor_out, sensor_offset=sensor_offset,
                    outputs=outputs, filt_x=phi[nx:, :nx], filt_u=g_u[nx:], filt_r0=g_0[nx:],
                    filt_r1=g_1[nx:], filt_c=g_c[nx:], weighted=feed)


_FILTERS = ("Wk", "Wj")
"""The weighting filters appended to the plant, in order: Wk on the pelvis, Wj on the head."""


_FILTER_BLOCKS = (8, 8)
"""Block lengths of `_filter_outputs`, innermost first: samples per block, then blocks per
block of the next level (see `_filter_blocks`)."""


def _block_matrices(phi, c, block):
    """For ``ξ_{k+1} = Φ ξ_k + d_k`` read as ``y_k = C ξ_k`` (host-side, float64), the constants
    of one level of blocking with L = `block` samples per block and ``h_m = C Φ^m``:

    - ``local`` (L nf, L n_out): outputs inside a block from the block's own drive
      (``y_m = Σ_{i<m} h_{m−1−i} d_i``, a lower-triangular block-Toeplitz matrix);
    - ``inject`` (L nf, nf): the state at the next block's start from the block's drive
      (``Σ_i Φ^{L−1−i} d_i``);
    - ``jump`` (nf, nf): ``Φ^L``, the state's transition from one block's start to the next;
    - ``free`` (nf, L n_out): outputs inside a block from the state at its start (``C Φ^m``).
    """
    nf, n_out = phi.shape[0], c.shape[0]
    powers = [np.eye(nf)]
    for _ in range(block):
        powers.append(powers[-1] @ phi)
    h = np.stack([c @ pw for pw in powers[:block]])  # (L, n_out, nf): h[m] = C Φ^m
    local = np.zeros((block, nf, block, n_out))  # [i, j, m, o]
    for m in range(1, block):
        local[:m, :, m, :] = h[m - 1::-1].transpose(0, 2, 1)
    inject = np.stack([powers[block - 1 - i].T for i in range(block)])  # [i, j, l]
    free = h.transpose(2, 0, 1)  # [j, m, o]
    return (local.reshape(block * nf, block * n_out), inject.reshape(block * nf, nf),
            powers[block], free.reshape(nf, block * n_out))


@functools.lru_cache(maxsize=16)
def _filter_blocks(dt: float, blocks: tuple[int, ...] = _FILTER_BLOCKS):
    """Host-side (float64) constants of the blocked filter recurrence, for one sample interval:
    one `_block_matrices` tuple per level of `blocks`.

    ``Φ_f`` is the exact one-step transition of the Wk and Wj filters (block diagonal: the same
    block the augmented discretization computes) and ``C`` maps their states to the two weighted
    outputs. The first level blocks the samples with that recurrence and those outputs; each
    further level blocks the previous level's blocks, with the previous ``jump`` as its
    transition and the state itself as its output (``C = I``): the states at the previous
    level's block starts are a recurrence of the same form, driven by its ``inject`` terms.
    """
    from scipy.linalg import expm  # host-side constants: no tracing, no compilation

    parts = []
    with jax.ensure_compile_time_eval():
        for name in _FILTERS:
            a, _, c, _ = (np.asarray(m) for m in comfort.weighting_state_space(name))
            parts.append((expm(a * dt), c))
    nf = sum(p.shape[0] for p, _ in parts)
    phi = np.zeros((nf, nf))
    c = np.zeros((len(parts), nf))
    i = 0
    for j, (p_j, c_j) in enumerate(parts):
        k = p_j.shape[0]
        phi[i:i + k, i:i + k] = p_j
        c[j, i:i + k] = c_j[0]
        i += k
    levels = []
    for block in blocks:
        levels.append(_block_matrices(phi, c, block))
        phi, c = levels[-1][2], np.eye(nf)
    return tuple(levels)


def _blocked_recurrence(drive, levels):
    """``y_k = C ξ_k`` for k = 0 … N − 1 of ``ξ_{k+1} = Φ ξ_k + d_k``, ``ξ_0 = 0``, from the
    drive (N, nf) and the `_filter_blocks` levels (their first's ``C`` and ``Φ``).

    Exact (the recurrence, regrouped): the samples are taken in blocks of L; inside a block the
    response to the block's own drive is one product with the constant block-Toeplitz
    ``local``, and the response to the state at the block's start one product with ``free``.
    The states at the blocks' starts are the same kind of recurrence, one per block, driven by
    the blocks' ``inject`` terms: the next level blocks it again, and the last one steps it in
    a scan. Nested levels keep every block short, so the Toeplitz products stay small (their
    cost grows with L), while the scan still takes only N / (L₁ L₂ …) steps.
    """
    (local, inject, jump, free), rest = levels[0], levels[1:]
    n, nf = drive.shape
    block = local.shape[0] // nf
    n_out = local.shape[1] // block
    n_blocks = -(-n // block)
    d = jnp.concatenate([drive, jnp.zeros((n_blocks * block - n, nf), drive.dtype)])
    d = d.reshape(n_blocks, block * nf)
    e = d @ inject
    if rest:
        starts = _blocked_recurrence(e, rest)
    else:
        def step(xi, e_b):
            return jump @ xi + e_b, xi

        _, starts = jax.lax.scan(step, jnp.zeros(nf, drive.dtype), e, unroll=8)
    y = d @ local + starts @ free
    return y.reshape(n_blocks * block, n_out)[:n]


def _filter_outputs(drive, dt, blocks: tuple[int, ...] | None = None):
    """The weighted outputs' filter part ``C ξ_k`` for k = 0 … N − 1, from the filters' drive
    ``d_k`` (N, nf) of ``ξ_{k+1} = Φ_f ξ_k + d_k`` with ``ξ_0 = 0``, in the dtype of `drive`:
    the blocked recurrence (`_blocked_recurrence`) with the block lengths `blocks` (default
    `_FILTER_BLOCKS`). Returns (N, 2): Wk at the pelvis, Wj at the head.
    """
    blocks = _FILTER_BLOCKS if blocks is None else tuple(blocks)
    levels = [tuple(jnp.asarray(m, drive.dtype) for m in level)
              for level in _filter_blocks(float(dt), blocks)]
    return _blocked_recurrence(drive, levels)


class _LoopStatic(eqx.Module):
    """The static settings of one closed-loop scan (hashable: part of the traced program)."""

    dt: float = eqx.field(static=True)
    nx: int = eqx.field(static=True)
    dtype: object = eqx.field(static=True)
    saturation: bool = eqx.field(static=True)
    unroll: int = eqx.field(static=True)
    remat: bool = eqx.field(static=True)
    n_s: int | None = eqx.field(static=True, default=None)
    """Length of the controller's folded linear state (`FrontEnd`); None: not folded."""
    stacked: bool = eqx.field(static=True, default=True)
    """The step as one product, ``[F G] [ζ; u]``, instead of ``F ζ + G u``. On a CPU one
    product per sample is the faster loop, but the worse one to differentiate in a vmapped
    batch, so the differentiated loop (`_plant_loop_fwd`) takes the two products."""
    reads: bool = eqx.field(static=True, default=True)
    """The controller reads the sensors (`_reads_sensors`). False: the step matrices and the
    drive have the plant state's rows only (`_plan`) and the readings stay those of the
    start."""


def _reads_sensors(controller) -> bool:
    """Whether `controller` reads the sensors: all but `Passive`, whose ride steps the plant
    state alone (its readings' rows, more than half the step's product and of its drive, would
    have no reader)."""
    return not isinstance(controller, Passive)


def _loop_static(plan: "_Plan", controller, *, dt, dtype, saturation, unroll,
                 remat) -> _LoopStatic:
    """The loop's static settings for the ride `plan` under `controller` (the motors off: the
    force is a constant zero, its product folds away, the step stays ``F ζ`` and forms the
    plant state alone: nothing reads the readings)."""
    return _LoopStatic(dt=dt, nx=plan.segments[0].n_plant, dtype=jnp.dtype(dtype),
                       saturation=saturation, unroll=unroll, remat=remat,
                       n_s=None if plan.front is None else plan.front.a.shape[0],
                       stacked=not isinstance(controller, Passive),
                       reads=_reads_sensors(controller))


def _loop(f_mat, g_mat, controller, peak, carry, w_all, static: _LoopStatic):
    """The closed loop over one time-invariant stretch: ``z = F ζ + G u + w_k`` per sample.

    `carry` = (ζ, o, controller state): ζ the step's input — the plant state ξ, and with a folded
    front end (`static.n_s` not None; `ambujax.controllers.FrontEnd`) the controller's linear
    state and features after it — and o what the controller reads: the sensor readings, or the
    front end's outputs. `w_all` = (w, f): w (N, len(z)) the per-step additive terms (road,
    constant force, sensor noise), f (N, 4) the feedforward forces added to the command, or
    None. Returns the final carry and the history (ζ_k, commanded force, applied force,
    controller record) stacked along axis 0; ξ_k is the first `nx` entries of ζ_k.
    """
    dt, nx, dtype = static.dt, static.nx, static.dtype
    folded = static.n_s is not None
    zeta0, o0, cstate0 = carry
    n_in = zeta0.shape[0]
    # Leaves of the controller state that its step passes through unchanged (precomputed
    # matrices such as a discretized reference model) are constants of the loop: they are
    # closed over instead of carried, so the backward pass does not store them per step.
    c_leaves, c_def = jax.tree_util.tree_flatten(cstate0)
    fixed = _invariant_leaves(controller, cstate0, o0, dt, folded=folded)

    def merge(varying):
        it = iter(varying)
        return jax.tree_util.tree_unflatten(
            c_def, [c if f else next(it) for c, f in zip(c_leaves, fixed)])

    def varying(cstate):
        return [c for c, f in zip(jax.tree_util.tree_leaves(cstate), fixed) if not f]

    if static.stacked:
        fg_mat = jnp.concatenate([f_mat, g_mat], axis=1)

    def body(carry, inputs):
        w_k, f_k = inputs
        zeta, o, c_var = carry
        cstate = merge(c_var)
        if folded:
            u_cmd, cstate_new = controller.step_front(cstate, o, dt)
        else:
            u_cmd, cstate_new = controller.step(cstate, _sensors.from_readings(o), dt)
        if jnp.shape(u_cmd) != (4,):
            raise ValueError(
                f"{type(controller).__name__}.step returned a force of shape "
                f"{jnp.shape(u_cmd)}; it must return one force per AVI motor, shape (4,) "
                "(FL, FR, RL, RR).")
        u_cmd = jnp.asarray(u_cmd, dtype)
        if f_k is not None:
            u_cmd = u_cmd + f_k
        u = _saturate(u_cmd, peak) if static.saturation else u_cmd
        if static.stacked:
            z = fg_mat @ jnp.concatenate([zeta, u]) + w_k
        else:
            z = f_mat @ zeta + g_mat @ u + w_k
        zeta_new, o_new = _split(z, (n_in, z.shape[0] - n_in)) if static.reads else (z, o)
        # Folded, ζ_k holds the linear state after this sample's update (`_fold`).
        shown = controller.with_linear_state(cstate_new, zeta[nx:]) if folded else cstate_new
        # The applied force is not recorded: it follows from the commanded one after the loop.
        # Inside, the saturated force then has one use (the step's product) and its tanh and
        # select fuse into one operation; recorded, each would be an operation of its own.
        return (zeta_new, o_new, varying(cstate_new)), (zeta, u_cmd, controller.record(shown))

    if static.remat:
        body = jax.checkpoint(body)
    (zeta, o, c_var), (zeta_h, u_cmd_h, rec_h) = jax.lax.scan(
        body, (zeta0, o0, varying(cstate0)), w_all, unroll=static.unroll)
    u_h = jax.vmap(lambda c: _saturate(c, peak))(u_cmd_h) if static.saturation else u_cmd_h
    return (zeta, o, merge(c_var)), (zeta_h, u_cmd_h, u_h, rec_h)


_LOOP_ADJOINT = True
"""Use the loop's own reverse-mode rule (`_plant_loop`); False: JAX's generic rule (benchmarks,
tests)."""


_FOLD_FRONT_END = True
"""Fold a controller's `FrontEnd` into the plant's step (`_fold`); False: call its `step` with
the readings, as for any controller (tests compare the two)."""


_GRAD_UNROLL = 2
"""Unrolling of the loop when it is differentiated (`_plant_loop_fwd`)."""


@eqx.filter_custom_vjp
def _plant_loop(args, static):
    """`_loop` with a reverse-mode rule that takes the step matrices' gradients out of the loop.

    Differentiated generically, the backward scan adds ``λ_k ξ_kᵀ`` and ``λ_k u_kᵀ`` (λ_k the
    cotangent of ``z_k``) into the gradients of the constant 44 × 20 and 44 × 4 matrices F and G at
    every sample. Here the scan is differentiated with F and G held constant; λ_k is the cotangent
    of the additive term ``w_k`` (``∂z_k/∂w_k = I``), which that backward pass returns for all k,
    so ``∂J/∂F = Λᵀ Ξ`` and ``∂J/∂G = Λᵀ U`` are two matrix products after the loop.
    """
    return _loop(*args, static)


@_plant_loop.def_fwd
def _plant_loop_fwd(perturbed, args, static):
    f_mat, g_mat, *rest = args
    diff, nondiff = eqx.partition(rest, eqx.is_inexact_array)

    # The linearized loop (its forward pass and, transposed, the backward scan) is unrolled
    # less than the forward-only loop: the backward body is several times larger, and its
    # copies, not its speed, set the gradient's compile time.
    lin_static = dataclasses.replace(static, unroll=min(static.unroll, _GRAD_UNROLL),
                                     stacked=False)

    def f(d):
        return _loop(f_mat, g_mat, *eqx.combine(d, nondiff), lin_static)

    # Linearized here, transposed in the backward pass: there the outputs that receive no
    # cotangent (typically the recorded controller states) are known and left out, so the
    # backward scan neither reads nor adds their zeros.
    out, lin = jax.linearize(f, diff)
    _, hist = out
    return out, (lin, hist[0], hist[2])


@_plant_loop.def_bwd
def _plant_loop_bwd(res, grad_obj, perturbed, args, static):
    lin, xi_hist, u_hist = res
    f_mat, g_mat, *rest = args
    diff, _ = eqx.partition(rest, eqx.is_inexact_array)
    # `grad_obj` has the outputs' structure, with None where an output gets no cotangent (and
    # where the output itself is None or not a float array).
    cts = jax.tree_util.tree_leaves(grad_obj, is_leaf=lambda x: x is None)
    keep = [g is not None for g in cts]

    def kept(t):
        leaves = jax.tree_util.tree_leaves(lin(t), is_leaf=lambda x: x is None)
        return [o for o, k in zip(leaves, keep) if k]

    (d_rest,) = jax.linear_transpose(kept, diff)([g for g, k in zip(cts, keep) if k])
    d_w = d_rest[-1][0]
    return (d_w.T @ xi_hist, d_w.T @ u_hist, *d_rest)


def _stretch(params, sched: "LoadSchedule", j: int, k_air, config, dt, dtype, chassis=False,
             scan=False):
    """Stretch `j` of the load schedule `sched`: its segment and its parameters.

    The air-spring pressures (hence `k_air`, the rates levelled with stretch 0's load) stay as
    they were: level control is slow. Each payload's change of weight since the start acts as a
    constant force at its point. The segment's coordinates are about the stretch's own CG.
    """
    p_j = sched.params_at(params, j)
    if j == 0:
        return _segment(p_j, config, dt, dtype, chassis=chassis, scan=scan), p_j
    model_tmp = _model.build_model(p_j, config, air_spring_stiffness=k_air)
    xc, yc = P.avi_centre(params)
    rows = _model.point_rows(model_tmp, p_j, xc + sched.dx, yc + sched.dy, on="compartment")
    force = -params.gravity * ((sched.mass[j] - sched.mass[0]) @ rows)
    return _segment(p_j, config, dt, dtype, k_air=k_air, force=force, chassis=chassis,
                    scan=scan), p_j


def _state_map(params_before, params_after, config, n, dtype):
    """The map of the plant state across a load change: the compartment's coordinates (the
    rigid body's, when non-isolated) move to the new CG, continuously in physical terms —
    heave at the new CG = heave at the old CG − Δx θ + Δy φ."""
    before = P.compartment_rigid_body(params_before)
    after = P.compartment_rigid_body(params_after)
    i0 = 7 if config == "isolated" else 4
    if config == "isolated":
        dx, dy = after.x - before.x, after.y - before.y
    else:
        body = P.body_rigid_body(params_before)
        old = P.combine(body, before)
        new = P.combine(body, after)
        dx, dy = new.x - old.x, new.y - old.y
    t = jnp.eye(n, dtype=dtype).at[i0, i0 + 1].set(-dx).at[i0, i0 + 2].set(dy)
    return jax.scipy.linalg.block_diag(t, t)


def _float_dtype(dtype):
    """`dtype` as float32 or float64, or None if it is neither."""
    try:
        d = jnp.dtype(dtype)
    except TypeError:
        return None
    return d if d in (jnp.dtype(jnp.float32), jnp.dtype(jnp.float64)) else None


def _leaf(name, x):
    """A float leaf; text where a number belongs is refused naming the field."""
    if isinstance(x, (str, bytes)):
        raise ValueError(f"{name} = {x!r} must be a number, not text.")
    try:
        return jnp.asarray(x, float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {x!r} must be a number.") from None


class LoadChange(eqx.Module):
    """A point mass added to the compartment during the ride (someone joins), at `time`.

    The payload is `mass` (kg) at `dx` forward and `dy` left of the AVI rectangle centre (m);
    `time` (s) is static (it splits the ride in two time-invariant stretches). The controller is
    not told.
    """

    time: float = eqx.field(static=True)
    mass: jax.Array = eqx.field(converter=lambda x: _leaf("LoadChange.mass", x))
    dx: jax.Array = eqx.field(converter=lambda x: _leaf("LoadChange.dx", x))
    dy: jax.Array = eqx.field(converter=lambda x: _leaf("LoadChange.dy", x))

    def __check_init__(self):
        # Alone, a load change can only be checked for its own ranges; where it stands and when
        # it joins are checked against the vehicle and the ride (`validation.check_load_change`).
        if isinstance(self.time, bool) or not isinstance(self.time, (int, float)) \
                or not np.isfinite(self.time):
            raise ValueError(f"LoadChange.time = {self.time!r} must be a finite number of seconds "
                             "(static: it splits the ride).")
        for name in ("mass", "dx", "dy"):
            if jnp.ndim(getattr(self, name)) != 0:
                raise ValueError(f"LoadChange.{name} has shape {jnp.shape(getattr(self, name))}; "
                                 "one load change is one point mass (scalars).")
        check_range("LoadChange.mass", self.mass, POSITIVE, "kg",
                    "It is the point mass that joins the compartment.")
        check_range("LoadChange.dx", self.dx, FINITE, "m")
        check_range("LoadChange.dy", self.dy, FINITE, "m")

    @classmethod
    def table5(cls, time: float, params: P.Params | None = None):
        """The paper's Table 5 specialist (78 kg) joining at `time` (s)."""
        loaded = P.table5(params)
        c = loaded.compartment
        return cls(time=time, mass=c.payload_mass[-1], dx=c.payload_dx[-1], dy=c.payload_dy[-1])

    def schedule(self) -> "LoadSchedule":
        """The same change as a `LoadSchedule`: one payload slot, empty, then `mass`."""
        zero = jnp.zeros_like(self.mass)
        return LoadSchedule(times=(self.time,), mass=jnp.stack([zero, self.mass])[:, None],
                            dx=self.dx[None], dy=self.dy[None])


class LoadSchedule(eqx.Module):
    """Payloads that join, leave or move about the compartment during the ride.

    The ride is cut at the switch `times` (s, static, increasing) into ``k + 1`` stretches;
    `mass` (kg, shape (k + 1, n)) is the mass standing at each of `n` payload points in each
    stretch, at `dx` forward and `dy` left of the AVI rectangle centre (m, shape (n,)). What
    stands there in stretch 0 is there from the start, levelled like the vehicle's own payload;
    a later change of weight is carried by the air springs at the levelled pressures and by the
    motors. A person who moves is a mass that leaves one point and joins another at the same
    switch. The controller is not told.

    Masses and positions are dynamic (they can be sampled, vmapped and differentiated); the
    switch times are static (each stretch is one time-invariant segment of the simulation).
    """

    times: tuple = eqx.field(static=True)
    mass: jax.Array = eqx.field(converter=lambda x: _leaf("LoadSchedule.mass", x))
    dx: jax.Array = eqx.field(converter=lambda x: _leaf("LoadSchedule.dx", x))
    dy: jax.Array = eqx.field(converter=lambda x: _leaf("LoadSchedule.dy", x))

    def __check_init__(self):
        times = self.times
        if not isinstance(times, tuple) or not times or not all(
                isinstance(t, (int, float)) and not isinstance(t, bool) and np.isfinite(t)
                for t in times):
            raise ValueError(f"LoadSchedule.times = {times!r} must be a non-empty tuple of "
                             "finite numbers of seconds (static: they split the ride).")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError(f"LoadSchedule.times = {times!r} must be strictly increasing.")
        k = len(times)
        if jnp.ndim(self.mass) != 2 or jnp.shape(self.mass)[0] != k + 1:
            raise ValueError(f"LoadSchedule.mass has shape {jnp.shape(self.mass)}; it must be "
                             f"(k + 1, n) = ({k + 1}, n): the mass at each of n points in each "
                             f"of the {k + 1} stretches between the {k} switch times.")
        n = jnp.shape(self.mass)[1]
        for name in ("dx", "dy"):
            if jnp.shape(getattr(self, name)) != (n,):
                raise ValueError(f"LoadSchedule.{name} has shape "
                                 f"{jnp.shape(getattr(self, name))}; it must be ({n},): one "
                                 "position per payload point.")
        check_range("LoadSchedule.mass", self.mass, NONNEGATIVE, "kg",
                    "It is the mass standing at each point (0: nobody there).")
        check_range("LoadSchedule.dx", self.dx, FINITE, "m")
        check_range("LoadSchedule.dy", self.dy, FINITE, "m")

    def params_at(self, params: P.Params, j: int) -> P.Params:
        """`params` with the payload of stretch `j` added to its own."""
        c = params.compartment
        return P.with_payload(params, jnp.concatenate([c.payload_mass, self.mass[j]]),
                              jnp.concatenate([c.payload_dx, self.dx]),
                              jnp.concatenate([c.payload_dy, self.dy]))

    def switch_samples(self, dt: float, n_steps: int) -> list[int]:
        """The samples at which the stretches after the first begin."""
        return [min(max(int(round(t / dt)), 1), n_steps) for t in self.times]


class SensorNoise(eqx.Module):
    """Seeded white noise and constant bias on every sensor channel.

    `std` and `bias` have one entry per mount-sensor field of `Measurement` (stroke m, stroke
    rate m/s, compartment velocity m/s, body velocity m/s, compartment and body acceleration
    m/s²), the same for the four corners; `chassis_std` and `chassis_bias` one per chassis field
    (suspension deflection m, its rate m/s, hub acceleration m/s², speed m/s), used only in rides
    whose controller reads the chassis sensors.
    """

    std: jax.Array = eqx.field(converter=lambda x: jnp.asarray(x, float), default=(0.0,) * 6)
    bias: jax.Array = eqx.field(converter=lambda x: jnp.asarray(x, float), default=(0.0,) * 6)
    seed: int = eqx.field(static=True, default=0)
    chassis_std: jax.Array = eqx.field(converter=lambda x: jnp.asarray(x, float),
                                       default=(0.0,) * 4)
    chassis_bias: jax.Array = eqx.field(converter=lambda x: jnp.asarray(x, float),
                                        default=(0.0,) * 4)

    def __check_init__(self):
        for names, fields in ((("std", "bias"), _sensors.MOUNT_FIELDS),
                              (("chassis_std", "chassis_bias"), _sensors.CHASSIS_FIELDS)):
            for name in names:
                if jnp.shape(getattr(self, name)) != (len(fields),):
                    raise ValueError(
                        f"SensorNoise.{name} has shape {jnp.shape(getattr(self, name))}; give "
                        f"one value per field, shape ({len(fields)},): {', '.join(fields)}.")
        check_range("SensorNoise.std", self.std, NONNEGATIVE)
        check_range("SensorNoise.bias", self.bias, FINITE)
        check_range("SensorNoise.chassis_std", self.chassis_std, NONNEGATIVE)
        check_range("SensorNoise.chassis_bias", self.chassis_bias, FINITE)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"SensorNoise.seed = {self.seed!r} must be a whole number.")

    def sample(self, n, dtype, chassis=False):
        """(n, ny) errors of n samples of the readings (ny = 24, 37 with `chassis`)."""
        key = jax.random.PRNGKey(self.seed)
        white = jax.random.normal(key, (n, _sensors.N_MOUNT), dtype)
        out = jnp.repeat(self.bias, 4)[None, :] + jnp.repeat(self.std, 4)[None, :] * white
        if not chassis:
            return out
        sizes = np.asarray(_sensors.CHASSIS_SIZES)
        white = jax.random.normal(jax.random.fold_in(key, 1), (n, _sensors.N_CHASSIS), dtype)
        extra = (jnp.repeat(self.chassis_bias, sizes)[None, :]
                 + jnp.repeat(self.chassis_std, sizes)[None, :] * white)
        return jnp.concatenate([out, extra], axis=1)


def _invariant_leaves(controller, cstate, y, dt, folded=False) -> list[bool]:
    """For each leaf of the controller state: does `controller.step` (`step_front` when the
    front end is `folded`; `y` its outputs) return it unchanged? Read off the traced step (an
    output variable that *is* its input variable)."""
    leaves, treedef = jax.tree_util.tree_flatten(cstate)

    def step(c_leaves, readings):
        c = jax.tree_util.tree_unflatten(treedef, c_leaves)
        if folded:
            return jax.tree_util.tree_leaves(controller.step_front(c, readings, dt)[1])
        return jax.tree_util.tree_leaves(controller.step(c, _sensors.from_readings(readings),
                                                         dt)[1])

    jaxpr = jax.make_jaxpr(step)(leaves, y).jaxpr
    ins = jaxpr.invars[:len(leaves)]
    outs = jaxpr.outvars
    if len(outs) != len(leaves):  # the step changed the state's structure: carry everything
        return [False] * len(leaves)
    return [o is i for o, i in zip(outs, ins)]


def traces() -> int:
    """How many times the simulator's loop has been traced (each trace is a compilation) in
    this process, counted by `equinox.debug.assert_max_traces`: a diagnostic for benchmarks,
    and the way to check that new values reuse a compiled program."""
    return eqx.debug.get_num_traces(_simulate)


class _Plan(eqx.Module):
    """The set-up of a ride: everything the loop needs, computed before it.

    One entry of `segments`, `params`, `drives` per time-invariant stretch (one without a load
    schedule); `state_maps[j]` carries the plant state into stretch ``j + 1``.
    """

    segments: list  # _Segment per stretch
    params: list  # the Params of each stretch
    state_maps: list  # (nx, nx) plant-state maps at the switches
    r: jax.Array  # (N + 1, 4) road heights under the wheels at the samples (m)
    meas_noise: jax.Array  # (N + 1, ny) sensor errors (and constant readings)
    drives: list  # (k1 − k0, len(z)) per-step additive terms of each stretch
    steps: list  # (F, G) step matrices of each stretch (`_fold`: with the front end folded;
    # the plant state's rows alone for a controller that reads no sensors, `_reads_sensors`)
    front: object  # the controller's `FrontEnd` (its readout padded to ny), or None
    carry: tuple  # the loop's initial (ζ_0, o_0, controller state)
    valid: jax.Array  # the validation layer's rules hold for the (traced) values
    fine_dt: jax.Array  # the dt rule holds
    t: jax.Array  # (N + 1,) sample times (s)
    bounds: tuple = eqx.field(static=True)  # first sample of each stretch, then N


def _front_end(controller, cstate, ny, dtype):
    """The controller's `FrontEnd` with its readout padded to the ride's `ny` readings (zero
    on the chassis and scanner readings), or None."""
    fe = controller.front_end(cstate)
    if fe is None:
        return None
    fe = _cast(fe, dtype)
    r = fe.readout
    if r.shape[1] != _sensors.N_MOUNT:
        raise ValueError(f"{type(controller).__name__}.front_end: the readout has shape "
                         f"{r.shape}; it reads the {_sensors.N_MOUNT} mount readings.")
    pad = jnp.zeros((r.shape[0], ny - r.shape[1]), dtype)
    return dataclasses.replace(fe, readout=jnp.concatenate([r, pad], axis=1))


def _fold(f_mat, g_mat, fe, nx):
    """The step matrices with the front end `fe` (`FrontEnd`) stacked under the plant's.

    The folded loop carries ``ζ_k = [ξ_k; s_{k+1}]`` — the controller's linear state one sample
    ahead, since ``s_{k+1} = A s_k + B R y_k`` is known as soon as the readings ``y_k`` are —
    and steps it with the plant: ``s_{k+2} = A s_{k+1} + B R y_{k+1}`` and ``o_{k+1} = O_s
    s_{k+1} + O_f R y_{k+1} + c`` with ``y_{k+1} = F_y ξ_k + G_y u_k + w_y``. Returns the step
    matrices from ``(ζ_k, u_k)`` to ``[ζ_{k+1}; o_{k+1}]`` and the (len(z), nx + ny) map T of
    the plant's additive terms ``[w_ξ; w_y]`` to theirs (the constant outputs: `_fold_const`).
    """
    rd, a, b, o_s, o_f = fe.readout, fe.a, fe.b, fe.out_s, fe.out_f
    n_s, n_o = a.shape[0], o_s.shape[0]
    dtype = f_mat.dtype
    ny = rd.shape[1]
    f_x, f_y = f_mat[:nx], f_mat[nx:]
    g_x, g_y = g_mat[:nx], g_mat[nx:]
    ins = jnp.concatenate([b @ rd, o_f @ rd])  # the linear state and the outputs from y
    f_new = jnp.block([[f_x, jnp.zeros((nx, n_s), dtype)], [ins @ f_y, jnp.concatenate([a, o_s])]])
    g_new = jnp.concatenate([g_x, ins @ g_y])
    t = jnp.block([[jnp.eye(nx, dtype=dtype), jnp.zeros((nx, ny), dtype)],
                   [jnp.zeros((n_s + n_o, nx), dtype), ins]])
    return f_new, g_new, t


def _fold_const(fe, nx):
    """The constant part of the folded additive terms: the front end's constant outputs."""
    return jnp.concatenate([jnp.zeros(nx + fe.a.shape[0], fe.out_c.dtype), fe.out_c])


def _front_carry(fe, xi, s, y):
    """The folded loop's ``(ζ, o)`` (`_fold`) at a sample with plant state `xi`, linear
    state `s` and readings `y`."""
    f = fe.readout @ y
    return jnp.concatenate([xi, fe.a @ s + fe.b @ f]), fe.out_s @ s + fe.out_f @ f + fe.out_c


def _drive_weights(seg: _Segment, reads: bool = True):
    """The (nx + ny, 9) weights of ``[r_k, r_{k+1}, 1]`` in the loop's per-step additive term
    ``[w_k; S w_k + D_r r_{k+1} + offset]``, ``w_k = G_0 r_k + G_1 r_{k+1} + const``; the
    plant state's (nx, 9) rows alone unless the controller `reads` the sensors."""
    nx = seg.g_0.shape[0]
    w0 = jnp.concatenate([seg.g_0, seg.s_x @ seg.g_0])
    w1 = jnp.concatenate([seg.g_1, seg.s_x @ seg.g_1 + seg.sensors.d_r])
    c = seg.const + jnp.concatenate([jnp.zeros(nx, seg.const.dtype), seg.sensor_offset])
    weights = jnp.concatenate([w0, w1, c[:, None]], axis=1)
    return weights if reads else weights[:nx]


def _plan(params, road, controller, speed, load_change, noise, *, config, n_steps, dt, dtype,
          check_dt, fold=True) -> _Plan:
    """The ride's set-up (`_Plan`): exact discretizations, road, sensor errors, loop inputs;
    the controller's front end folded into the step matrices unless `fold` is False."""
    sched = None if load_change is None else (
        load_change.schedule() if isinstance(load_change, LoadChange) else load_change)
    chassis = _sensors.wants_chassis(controller)
    scanner = _sensors.scanner_of(controller)
    scan = scanner is not None
    if sched is None:
        seg1, p0 = _segment(params, config, dt, dtype, chassis=chassis, scan=scan), params
    else:
        seg1, p0 = _stretch(params, sched, 0, None, config, dt, dtype, chassis, scan)
        k_air = P.air_spring_stiffness(p0)  # levelled with what stands there at the start
    nx = seg1.n_plant
    t = jnp.arange(n_steps + 1, dtype=dtype) * dt
    r = wheel_inputs(road, speed, params.geometry.wheelbase, t).astype(dtype)
    n_y = seg1.s_x.shape[0] - (_sensors.N_SCAN if scan else 0)
    meas_noise = (jnp.zeros((n_steps + 1, n_y), dtype) if noise is None
                  else noise.sample(n_steps + 1, dtype, chassis))
    if chassis:  # the CAN bus's speed: the last chassis reading, constant over the ride
        meas_noise = meas_noise.at[:, -1].add(speed)
    if scan:  # the road scanner's readings, after the chassis sensors
        meas_noise = jnp.concatenate(
            [meas_noise, scanner.readings(road, speed, t, dt).astype(dtype)], axis=1)

    cstate0 = controller.init(dt)
    front = _front_end(controller, cstate0, seg1.s_x.shape[0], dtype) if fold else None
    # The readings' errors are zero without noise, chassis sensors or a scanner: not added.
    noisy = noise is not None or chassis or scan
    reads = _reads_sensors(controller)

    def drive(seg, k0, k1, t_map=None):
        """Per-step additive terms of steps k0..k1-1 (road, constant force, sensor noise):
        ``[w_k; S w_k + D_r r_{k+1} + offset + noise]`` with ``w_k = G_0 r_k + G_1 r_{k+1} +
        const``, as one product of ``[r_k, r_{k+1}, 1]`` with their (nx + ny, 9) weights (the
        small matrices are formed once, not inside the per-sample arithmetic); with a folded
        front end, mapped by `t_map` (`_fold`) into the folded terms; for a controller that
        reads no sensors (`_reads_sensors`), ``w_k`` alone."""
        n = k1 - k0
        nx_ = seg.g_0.shape[0]
        weights = _drive_weights(seg, reads)
        inputs = jnp.concatenate([r[k0:k1], r[k0 + 1:k1 + 1], jnp.ones((n, 1), dtype)], axis=1)
        errors = meas_noise[k0 + 1:k1 + 1]
        if t_map is None:
            if not noisy or not reads:  # the errors are those of readings nothing reads
                return inputs @ weights.T
            noise = jnp.concatenate([jnp.zeros((n, nx_), dtype), errors], axis=1)
            return inputs @ weights.T + noise
        weights = (t_map @ weights).at[:, -1].add(_fold_const(front, nx_))
        out = inputs @ weights.T
        return out + errors @ t_map[:, nx_:].T if noisy else out

    # The rules of the validation layer, evaluated on the (traced) values: a ride that breaks
    # one is failed, not computed into numbers that read as comfort.
    valid = P.is_valid(p0) & ~jnp.any(_validation.SPEED.bad(speed, jnp))
    fine_dt = (jnp.asarray(True) if not check_dt else
               _validation.dt_fits(dt, _validation.fastest_frequency(params, config)))
    xi0 = jnp.zeros(nx, dtype)
    y0 = seg1.sensors(xi0, jnp.zeros(4, dtype), r[0]) + seg1.sensor_offset + meas_noise[0]
    bounds = [0] + ([] if sched is None else sched.switch_samples(dt, n_steps)) + [n_steps]
    segments, plist, maps = [seg1], [p0], []
    for j in range(1, len(bounds) - 1):
        seg, p_next = _stretch(params, sched, j, k_air, config, dt, dtype, chassis, scan)
        maps.append(_state_map(plist[-1], p_next, config, seg.model.n_dof, dtype))
        valid = valid & P.is_valid(p_next)
        segments.append(seg)
        plist.append(p_next)
    if front is None:
        steps = [(seg.f_mat, seg.g_mat) if reads else (seg.f_mat[:nx], seg.g_mat[:nx])
                 for seg in segments]
        drives = [drive(seg, k0, k1) for seg, k0, k1 in zip(segments, bounds[:-1], bounds[1:])]
        carry = (xi0, y0, cstate0)
    else:
        folds = [_fold(seg.f_mat, seg.g_mat, front, nx) for seg in segments]
        steps = [(f, g) for f, g, _ in folds]
        drives = [drive(seg, k0, k1, t_map) for seg, k0, k1, (_, _, t_map)
                  in zip(segments, bounds[:-1], bounds[1:], folds)]
        s0 = jnp.asarray(controller.linear_state(cstate0), dtype)  # an empty default is float64
        carry = (*_front_carry(front, xi0, s0, y0), cstate0)
    return _Plan(segments=segments, params=plist, state_maps=maps, r=r, meas_noise=meas_noise,
                 drives=drives, steps=steps, front=front, carry=carry, valid=valid,
                 fine_dt=fine_dt, t=t, bounds=tuple(bounds))


def _run(plan: _Plan, controller, peak, feedforward, static: _LoopStatic, adjoint: bool):
    """The closed loop over every stretch of `plan`: the history of each (`_loop`)."""
    carry, hists = plan.carry, []
    bounds = plan.bounds
    for j, (seg, k0, k1) in enumerate(zip(plan.segments, bounds[:-1], bounds[1:])):
        if j > 0:
            zeta, _, cstate = carry
            xi = plan.state_maps[j - 1] @ zeta[:static.nx]
            # The sensors at the switch already read the new plant (the mass is there).
            u_prev = hists[-1][2][-1]
            y = seg.sensors(xi, u_prev, plan.r[k0]) + seg.sensor_offset + plan.meas_noise[k0]
            if plan.front is None:
                carry = (xi, y, cstate)
            else:  # the controller's linear state goes on, from the last sample's update
                s = hists[-1][0][-1][static.nx:]
                carry = (*_front_carry(plan.front, xi, s, y), cstate)
        f_mat, g_mat = plan.steps[j]
        w_all = (plan.drives[j], None if feedforward is None else feedforward[k0:k1])
        if adjoint:
            carry, hist = _plant_loop((f_mat, g_mat, controller, peak, carry, w_all), static)
        else:
            carry, hist = _loop(f_mat, g_mat, controller, peak, carry, w_all, static)
        hists.append(hist)
    return hists


_OUTPUTS = ("pelvis_acc", "stroke", "stroke_rate", "head_acc", "comp_rot_acc", "patient_disp",
            "suspension", "tyre_force")
"""The trajectory's outputs of the plant (`_Segment.outputs`), in the order of `_output_rows`:
first those `ride_metrics` reads (`_METRIC_OUTPUTS` of them), then the rest."""

_METRIC_OUTPUTS = 3
"""How many of `_OUTPUTS`, from the first, `ride_metrics` reads: they and the weighting filters'
rows form one product, the rest another, which a program of the metrics alone leaves out."""


def _output_rows(seg: _Segment):
    """Every output of the assembly as rows on ``[ξ_k, u_k, r_k, r_{k+1}]``, stacked in two
    groups: the outputs the metrics read (the first `_METRIC_OUTPUTS` of `_OUTPUTS`), the
    weighted outputs' plant feedthrough (`_Segment.weighted`) and the filters' drive
    (`_Segment.filter_drive`); then the other outputs. Returns per group the (rows, nx + 12)
    matrix, the constant offsets, each block's size and each block's name, in order."""
    dtype = seg.f_mat.dtype

    def row(o):
        return jnp.concatenate([o.c, o.d_u, o.d_r, jnp.zeros((o.c.shape[0], 4), dtype)], axis=1)

    def plant(names):
        mats, offs = [], []
        for name in names:
            o, off = seg.outputs[name]
            mats.append(row(o))
            offs.append(jnp.broadcast_to(jnp.asarray(off, dtype), (o.c.shape[0],)))
        return mats, offs

    mats, offs = plant(_OUTPUTS[:_METRIC_OUTPUTS])
    for name in ("pelvis_wk", "head_wj"):
        o = seg.weighted[name]
        mats.append(row(o))
        offs.append(jnp.zeros(o.c.shape[0], dtype))
    mats.append(seg.filter_rows)
    offs.append(seg.filt_c)
    more_mats, more_offs = plant(_OUTPUTS[_METRIC_OUTPUTS:])
    names = (_OUTPUTS[:_METRIC_OUTPUTS] + ("pelvis_wk", "head_wj", "drive"),
             _OUTPUTS[_METRIC_OUTPUTS:])
    return tuple((jnp.concatenate(m), jnp.concatenate(o), tuple(x.shape[0] for x in m), n)
                 for m, o, n in zip((mats, more_mats), (offs, more_offs), names))


def _assemble(plan: _Plan, hists, *, dt, config) -> Trajectory:
    """The trajectory from the loop's histories: outputs, weighting filters, outcome.

    Every output is linear in the recorded ``[ξ_k, u_k, r_k, r_{k+1}]``: per stretch, one
    product with the stacked rows of `_output_rows` gives those the metrics read (the plant's
    outputs, the weighted outputs' feedthrough and the filters' drive), another the other
    outputs, instead of three or four small products per output."""
    r = plan.r
    nx = plan.segments[0].n_plant
    hists = [(h[0][:, :nx], *h[1:]) for h in hists]  # ξ_k: the first nx entries of ζ_k
    parts, groups = ([], []), ()
    for seg, h, a, b in zip(plan.segments, hists, plan.bounds[:-1], plan.bounds[1:]):
        inputs = jnp.concatenate([h[0], h[2], r[a:b], r[a + 1:b + 1]], axis=1)
        groups = _output_rows(seg)
        for part, (rows, offs, _, _) in zip(parts, groups):
            part.append(inputs @ rows.T + offs[None, :])
    out = {}
    for part, (_, _, sizes, names) in zip(parts, groups):
        out.update(zip(names, _split(jnp.concatenate(part), sizes, axis=1)))
    # The weighting filters, driven by the recorded plant trajectory (exact; see the docstring).
    filtered = _filter_outputs(out["drive"], dt)

    xi_all = jnp.concatenate([h[0] for h in hists])
    u_cmd = jnp.concatenate([h[1] for h in hists])
    u = jnp.concatenate([h[2] for h in hists])
    cstates = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *[h[3] for h in hists])
    x = xi_all
    return Trajectory(
        t=plan.t[:-1],
        x=x,
        road=r[:-1],
        force_cmd=u_cmd,
        force=u,
        pelvis_acc=out["pelvis_acc"][:, 0],
        head_acc=out["head_acc"][:, 0],
        pelvis_wk=filtered[:, _FILTERS.index("Wk")] + out["pelvis_wk"][:, 0],
        head_wj=filtered[:, _FILTERS.index("Wj")] + out["head_wj"][:, 0],
        comp_rot_acc=out["comp_rot_acc"],
        stroke=out["stroke"],
        stroke_rate=out["stroke_rate"],
        patient_disp=out["patient_disp"],
        body_disp=x[:, 4],
        suspension=out["suspension"],
        tyre_force=out["tyre_force"],
        controller_state=cstates,
        status=_status(x, u, plan.valid, plan.fine_dt),
        dt=dt,
        config=config,
    )


@_xla.jit
@eqx.debug.assert_max_traces(max_traces=None)
def _simulate(params, road, controller, speed, load_change, noise, feedforward, *, config,
              fold, n_steps, dt,
              saturation, dtype, unroll, remat, adjoint, check_dt, metrics=False):
    plan = _plan(params, road, controller, speed, load_change, noise, config=config,
                 n_steps=n_steps, dt=dt, dtype=dtype, check_dt=check_dt, fold=fold)
    static = _loop_static(plan, controller, dt=dt, dtype=dtype, saturation=saturation,
                          unroll=unroll, remat=remat)
    hists = _run(plan, controller, params.motor.peak_force, feedforward, static, adjoint)
    traj = _assemble(plan, hists, dt=dt, config=config)
    return ride_metrics(traj) if metrics else traj


METRICS = {
    "a_w": ("m/s²", "Wk-weighted r.m.s. acceleration at the pelvis"),
    "a_w_head": ("m/s²", "Wj-weighted r.m.s. acceleration at the head"),
    "vdv": ("m/s^1.75", "vibration dose value at the pelvis (Wk)"),
    "mtvv": ("m/s²", "maximum transient vibration value at the pelvis (Wk, 1 s)"),
    "crest_factor": ("-", "crest factor of the Wk-weighted pelvis acceleration"),
    "peak_acc": ("m/s²", "largest |unweighted pelvis acceleration|"),
    "max_stroke": ("m", "largest |AVI stroke|"),
    "max_force": ("N", "largest |applied motor force|"),
    "max_speed": ("m/s", "largest |motor speed| (stroke rate)"),
    "rms_force": ("N", "largest r.m.s. motor force over the four motors"),
    "max_force_cmd": ("N", "largest |commanded motor force|"),
}
"""The metrics of `ride_metrics`, in order: name -> (unit, label). The one definition of their
units, read by the command line, sweeps, sensitivity reports and the design reports."""


def _metric_values(traj: Trajectory) -> dict:
    """The formulas of `ride_metrics`, whatever the ride's status."""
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
        "max_force_cmd": jnp.max(jnp.abs(traj.force_cmd)),
    }


def _status_of(traj: Trajectory, values: dict):
    """`ride_status` from the metric values `_metric_values` gave."""
    finite = jnp.all(jnp.stack([jnp.isfinite(v) for v in values.values()]))
    return jnp.where((traj.status == STATUS_OK) & ~finite, STATUS_NONFINITE,
                     traj.status).astype(jnp.int32)


def ride_status(traj: Trajectory) -> jax.Array:
    """The outcome of a ride as every pipeline reports it (int32 code, `status_message`): the
    trajectory's `Trajectory.status`, or `STATUS_NONFINITE` where the trajectory is fine but one
    of its `ride_metrics` cannot be formed. `ride_metrics`, the design problem's limits
    (`ambujax.design.ride_outputs`), sweeps and the command line all read it, so no two of them
    can disagree about one ride. Works under `jit`/`vmap` (one code per ride)."""
    return _status_of(traj, _metric_values(traj))


def ride_metrics(traj: Trajectory) -> dict:
    """Comfort and hardware metrics of a trajectory, as a dict of scalar arrays (differentiable).

    Keys and units: `METRICS` — the ISO 2631-1 comfort metrics of the patient (``a_w`` at the
    pelvis, Wk; ``a_w_head``, Wj; ``vdv``; ``mtvv`` with τ = 1 s; ``crest_factor``), the largest
    unweighted pelvis acceleration and the hardware's peaks: stroke, applied and commanded motor
    force, motor speed, and the largest r.m.s. motor force over the four motors. Every metric of
    a failed ride (`ride_status` not `STATUS_OK`: among others a ride that never moved,
    `STATUS_UNEXCITED`) is NaN; `status_message` says why it failed.
    """
    values = _metric_values(traj)
    # A failed ride has no comfort: NaN, never a number that reads as one (a NaN trajectory
    # would otherwise give a_w = 0 through the roots' zero branch).
    ok = _status_of(traj, values) == STATUS_OK
    return {k: jnp.where(ok, v, jnp.nan) for k, v in values.items()}
