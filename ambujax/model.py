"""Linear multibody model of the ambulance: element assembly of M, C, K and the state space.

Two configurations:

* ``"nonisolated"`` (7 DOF, 14 states): four wheel heaves, body heave, pitch and roll; the
  compartment is rigidly part of the body (mass, CG and inertia combined by the parallel-axis
  theorem).
* ``"isolated"`` (10 DOF, 20 states): the seven above, the body now *without* the compartment,
  plus compartment heave, pitch and roll, joined to the body by four AVI units (air spring,
  damper and linear motor in parallel) at the corners of the AVI rectangle.

Generalized coordinates, in this order::

    z_w_fl, z_w_fr, z_w_rl, z_w_rr,   wheel heaves (m)
    z_b, theta_b, phi_b,              body heave (m), pitch (rad), roll (rad) at the body's CG
    z_c, theta_c, phi_c               compartment heave, pitch, roll at its CG (isolated only)

A point (x, y) of a rigid body with CG (x_g, y_g) moves vertically by
``z − (x − x_g) θ + (y − y_g) φ`` (positive pitch lowers the nose, positive roll raises the left).

The matrices are never written out by hand: every spring or damper is an *element* whose
deflection is a row vector ``g`` over the coordinates (and ``h`` over the four road heights), and
it adds ``k g gᵀ`` to K, ``c g gᵀ`` to C and ``k g hᵀ`` to the road input matrix. Symmetry holds
by construction, and the 7-DOF model is the limit of the 10-DOF one as the AVI stiffness grows.

The state is ``x = [q, q̇]`` and ``ẋ = A x + B_u u + B_r r`` with motor forces ``u`` (N, one per
AVI, positive pushing the compartment up and the body down) and road heights ``r`` (m) under the
wheels FL, FR, RL, RR.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from . import _linalg
from . import params as P
from ._checks import is_traced

CONFIGS = ("nonisolated", "isolated")
CORNERS = ("fl", "fr", "rl", "rr")
NONISOLATED_DOFS = ("z_w_fl", "z_w_fr", "z_w_rl", "z_w_rr", "z_b", "theta_b", "phi_b")
ISOLATED_DOFS = NONISOLATED_DOFS + ("z_c", "theta_c", "phi_c")

_BODY = slice(4, 7)
_COMP = slice(7, 10)


def _check_config(config):
    if config not in CONFIGS:
        raise ValueError(f"unknown config {config!r}; choose one of {', '.join(CONFIGS)}.")


class Model(eqx.Module):
    """Second-order model ``M q̈ + C q̇ + K q = B_u u + B_r r`` plus kinematic output rows.

    Build it with `build_model`. All arrays are dynamic (differentiable) leaves; only the
    configuration name and the DOF names are static.
    """

    config: str = eqx.field(static=True)
    dofs: tuple = eqx.field(static=True)
    mass: jax.Array
    """(n, n) mass matrix (kg, kg m²)."""
    damping: jax.Array
    """(n, n) damping matrix (N s/m, ...)."""
    stiffness: jax.Array
    """(n, n) stiffness matrix (N/m, ...)."""
    b_force: jax.Array
    """(n, 4) generalized force per unit motor force (-, m)."""
    b_road: jax.Array
    """(n, 4) generalized force per unit road height (N/m, N)."""
    stroke_rows: jax.Array
    """(4, n) AVI strokes: compartment minus body at each mount (m per unit q); zero when
    non-isolated. Positive = extension."""
    body_mount_rows: jax.Array
    """(4, n) vertical displacement of the body at the AVI mounts."""
    comp_mount_rows: jax.Array
    """(4, n) vertical displacement of the compartment floor at the AVI mounts (the body's, when
    non-isolated)."""
    patient_rows: jax.Array
    """(2, n) vertical displacement at the patient's pelvis and head."""
    suspension_rows: jax.Array
    """(4, n) suspension deflections: body minus wheel at each corner (m per unit q)."""
    wheel_rows: jax.Array
    """(4, n) wheel heaves."""
    tyre_stiffness: jax.Array
    """(4,) tyre stiffness per wheel (N/m)."""
    comp_rotation_rows: jax.Array
    """(2, n) compartment pitch and roll (the body's, when non-isolated) (rad per unit q)."""

    @property
    def n_dof(self) -> int:
        return len(self.dofs)

    @property
    def n_states(self) -> int:
        return 2 * len(self.dofs)


def _rigid_mass(body: P.RigidBody):
    zero = jnp.zeros_like(body.mass)
    return jnp.stack([
        jnp.stack([body.mass, zero, zero]),
        jnp.stack([zero, body.i_yy, -body.i_xy]),
        jnp.stack([zero, -body.i_xy, body.i_xx]),
    ])


def _point_rows(n, idx: slice, body: P.RigidBody, x, y):
    """Rows (k, n) of the vertical displacement of points (x, y) (each (k,)) of a rigid body."""
    k = x.shape[0]
    rows = jnp.zeros((k, n), dtype=x.dtype)
    rows = rows.at[:, idx.start].set(1.0)
    rows = rows.at[:, idx.start + 1].set(-(x - body.x))
    rows = rows.at[:, idx.start + 2].set(y - body.y)
    return rows


def build_model(params: P.Params, config: str = "isolated", *,
                air_spring_stiffness=None) -> Model:
    """Assemble the model of the ambulance in configuration `config` from `params`.

    **Arguments:**

    - `params`: an `ambujax.Params`, validated (`ambujax.params.validate`) when its values are
      concrete; traced values cannot be checked here (`ambujax.simulate` checks them with
      `ambujax.params.is_valid` and fails the ride instead).
    - `config`: ``"isolated"`` (10 DOF, AVI-isolated compartment) or ``"nonisolated"`` (7 DOF).
    - `air_spring_stiffness`: (4,) air-spring rates (N/m) to use instead of those that level
      control gives for the current load (e.g. just after a load change, before re-levelling).

    **Returns:** a `Model`. Differentiable with respect to every parameter.
    """
    _check_config(config)
    if not is_traced(params):
        P.validate(params)
    isolated = config == "isolated"
    dofs = ISOLATED_DOFS if isolated else NONISOLATED_DOFS
    n = len(dofs)
    dtype = jnp.result_type(*jax.tree_util.tree_leaves(params))  # float32 if params are

    body = P.body_rigid_body(params)
    comp = P.compartment_rigid_body(params)
    carrier = body if isolated else P.combine(body, comp)

    mass = jnp.zeros((n, n), dtype)
    mass = mass.at[jnp.arange(4), jnp.arange(4)].set(params.body.wheel_mass)
    mass = mass.at[_BODY, _BODY].set(_rigid_mass(carrier))
    if isolated:
        mass = mass.at[_COMP, _COMP].set(_rigid_mass(comp))

    wx, wy = P.wheel_positions(params)
    mx, my = P.avi_mounts(params)
    px, py = P.patient_points(params)
    wheel_rows = jnp.eye(4, n, dtype=dtype)
    body_at_wheels = _point_rows(n, _BODY, carrier, wx, wy)
    suspension_rows = body_at_wheels - wheel_rows
    body_mount_rows = _point_rows(n, _BODY, carrier, mx, my)
    if isolated:
        comp_mount_rows = _point_rows(n, _COMP, comp, mx, my)
        patient_rows = _point_rows(n, _COMP, comp, px, py)
        rot = jnp.zeros((2, n), dtype).at[0, 8].set(1.0).at[1, 9].set(1.0)
    else:
        comp_mount_rows = body_mount_rows
        patient_rows = _point_rows(n, _BODY, carrier, px, py)
        rot = jnp.zeros((2, n), dtype).at[0, 5].set(1.0).at[1, 6].set(1.0)
    stroke_rows = comp_mount_rows - body_mount_rows

    s = params.suspension
    t = params.tyres
    k_susp = jnp.stack([s.k_front, s.k_front, s.k_rear, s.k_rear])
    c_susp = jnp.stack([s.c_front, s.c_front, s.c_rear, s.c_rear])
    k_tyre = jnp.stack([t.k_front, t.k_front, t.k_rear, t.k_rear])

    # Elements: (deflection rows g (e, n), road rows h (e, 4), stiffness (e,), damping (e,)).
    zeros4 = jnp.zeros((4, 4), dtype)
    elements = [
        # Tyres: deflection z_w - r (road pushes the wheel up).
        (wheel_rows, jnp.eye(4, dtype=dtype), k_tyre, jnp.zeros(4, dtype)),
        # Primary suspension: body point minus wheel.
        (suspension_rows, zeros4, k_susp, c_susp),
        # Front anti-roll bar: difference of the left and right front deflections.
        ((suspension_rows[0] - suspension_rows[1])[None, :], jnp.zeros((1, 4), dtype),
         s.k_antiroll_front[None], jnp.zeros(1, dtype)),
    ]
    if isolated:
        k_air = (P.air_spring_stiffness(params) if air_spring_stiffness is None
                 else jnp.asarray(air_spring_stiffness, dtype))
        c_air = jnp.broadcast_to(params.air_spring.damping, (4,))
        elements.append((stroke_rows, zeros4, k_air, c_air))

    stiffness = jnp.zeros((n, n), dtype)
    damping = jnp.zeros((n, n), dtype)
    b_road = jnp.zeros((n, 4), dtype)
    for g, h, k, c in elements:
        stiffness = stiffness + jnp.einsum("e,ei,ej->ij", k, g, g)
        damping = damping + jnp.einsum("e,ei,ej->ij", c, g, g)
        b_road = b_road + jnp.einsum("e,ei,ej->ij", k, g, h)

    # Motor i pushes the compartment up and the body down at mount i: the generalized force is
    # the stroke row (virtual work u δstroke). Zero when non-isolated.
    b_force = stroke_rows.T

    return Model(
        config=config, dofs=dofs, mass=mass, damping=damping, stiffness=stiffness,
        b_force=b_force, b_road=b_road, stroke_rows=stroke_rows,
        body_mount_rows=body_mount_rows, comp_mount_rows=comp_mount_rows,
        patient_rows=patient_rows, suspension_rows=suspension_rows, wheel_rows=wheel_rows,
        tyre_stiffness=k_tyre, comp_rotation_rows=rot,
    )


class StateSpace(eqx.Module):
    """``ẋ = a x + b_u u + b_r r`` with ``x = [q, q̇]``."""

    a: jax.Array
    b_u: jax.Array
    b_r: jax.Array


def state_space(model: Model) -> StateSpace:
    """First-order form of `model` (states: positions then velocities)."""
    n = model.n_dof
    # M⁻¹ [K, C, B_force, B_road] in one solve (`ambujax._linalg.solve`: no LAPACK call).
    minv = _linalg.solve(model.mass, jnp.concatenate(
        [model.stiffness, model.damping, model.b_force, model.b_road], axis=1))
    minv_k, minv_c, minv_f, minv_r = jnp.split(minv, [n, 2 * n, 2 * n + 4], axis=1)
    dtype = minv_k.dtype
    a = jnp.block([[jnp.zeros((n, n), dtype), jnp.eye(n, dtype=dtype)], [-minv_k, -minv_c]])
    zn4 = jnp.zeros((n, 4), dtype)
    b_u = jnp.concatenate([zn4, minv_f])
    b_r = jnp.concatenate([zn4, minv_r])
    return StateSpace(a, b_u, b_r)


class Output(eqx.Module):
    """A linear output ``y = c x + d_u u + d_r r`` of the state space."""

    c: jax.Array
    d_u: jax.Array
    d_r: jax.Array

    def __call__(self, x, u, r):
        """Evaluate for one sample or a time series (leading axes broadcast)."""
        return x @ self.c.T + u @ self.d_u.T + r @ self.d_r.T


def displacement_output(model: Model, rows) -> Output:
    """Displacement of the coordinates combination `rows` (k, n)."""
    k, n = rows.shape
    z4 = jnp.zeros((k, 4), rows.dtype)
    return Output(jnp.concatenate([rows, jnp.zeros_like(rows)], axis=1), z4, z4)


def velocity_output(model: Model, rows) -> Output:
    """Velocity of the coordinates combination `rows` (k, n)."""
    k, n = rows.shape
    z4 = jnp.zeros((k, 4), rows.dtype)
    return Output(jnp.concatenate([jnp.zeros_like(rows), rows], axis=1), z4, z4)


def acceleration_output(model: Model, rows) -> Output:
    """Acceleration of the coordinates combination `rows` (k, n): ``rows M⁻¹ (B_u u + B_r r −
    K q − C q̇)``, with the direct feedthrough of the motor forces."""
    g_minv = _linalg.solve(model.mass.T, rows.T).T  # rows M⁻¹ (M symmetric)
    c = jnp.concatenate([-g_minv @ model.stiffness, -g_minv @ model.damping], axis=1)
    return Output(c, g_minv @ model.b_force, g_minv @ model.b_road)


def tyre_force_output(model: Model) -> Output:
    """Dynamic tyre forces ``k_t (r − z_w)`` (N), FL, FR, RL, RR (positive = more load)."""
    kw = model.tyre_stiffness[:, None] * model.wheel_rows
    z4 = jnp.zeros((4, 4), kw.dtype)
    return Output(jnp.concatenate([-kw, jnp.zeros_like(kw)], axis=1), z4,
                  jnp.diag(model.tyre_stiffness))


def point_rows(model: Model, params: P.Params, x, y, on: str = "compartment"):
    """Rows (k, n) of the vertical displacement of points (x, y) (m, front-axle frame, each (k,))
    on ``"compartment"`` (the body, when non-isolated) or ``"body"``."""
    if on not in ("compartment", "body"):
        raise ValueError(f"on={on!r}: choose 'compartment' or 'body'.")
    x = jnp.atleast_1d(jnp.asarray(x, float))
    y = jnp.atleast_1d(jnp.asarray(y, float))
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"point_rows: x and y must be 1-D of one shape; got {x.shape}, {y.shape}.")
    body = P.body_rigid_body(params)
    comp = P.compartment_rigid_body(params)
    n = model.n_dof
    if model.config == "isolated":
        if on == "compartment":
            return _point_rows(n, _COMP, comp, x, y)
        return _point_rows(n, _BODY, body, x, y)
    return _point_rows(n, _BODY, P.combine(body, comp), x, y)
