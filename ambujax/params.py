"""Physical parameters of the ambulance, its patient compartment and the AVI units.

Every parameter set is an immutable PyTree (`equinox.Module`): all numbers are dynamic leaves, so
any of them can be swept with `jax.vmap` or differentiated with `jax.grad`. Units are SI and are
stated once, at the field that defines them.

Frame and conventions (see also `ambujax.model`):

* x forward, y left, z up; origin at the centre of the front axle (so the rear axle sits at
  ``x = -wheelbase``); the left wheels at ``y = +track/2``, the right wheels at ``y = -track/2``.
* Corners are always ordered FL, FR, RL, RR (front-left, front-right, rear-left, rear-right).
* Coordinates are measured from static equilibrium; gravity is carried by static preload.

Readings of the source paper taken here (the paper's Table 3 lost its row names):

* Combined (body + nominal compartment) centre of gravity from Table 2: ``a1 = 3.281 m`` behind
  the front axle, ``b1 = 1.08275 m`` ahead of the rear axle, ``c1 = 0.712 m`` from the right and
  ``d1 = 0.714 m`` from the left wheels (so the track is ``c1 + d1 = 1.426 m``, front and rear
  alike, and the CG sits 1 mm right of the centre line).
* The body-alone CG is *derived*: it is placed so that body + nominal compartment have Table 2's
  combined CG. Adding a payload to the compartment later moves only the compartment's CG.
* Body-alone inertia ``I_yy = 3500``, ``I_xx = 900 kg m²`` is an assumption (not in the paper).
* Compartment inertia ``I_yy = 1139``, ``I_xx = 524 kg m²`` is that of a uniform 1105 kg box
  2.96 x 1.44 x 1.9 m; the paper's 29267 kg m² implies a 5 m radius of gyration and is not used.
* The 20 kN/m row of Table 3 is kept as an optional front anti-roll stiffness, default 0.
* The front AVI row is 1.406 m behind the front axle (the paper's "813 mm to the rear axle"
  contradicts this; the 1.406 m figure is kept). The rectangle is centred on the centre line.
* The linear motors' forcer mass (5.05 kg) is taken as part of the compartment mass.
* Air spring (paper Eq. 1, read with consistent units): ``K_a = γ F_s A_c / V0`` with the static
  load ``F_s`` of each corner. Level control keeps the compartment level, so every corner's
  pressure follows its own static load: the compartment weight is split over the four corners
  bilinearly from the CG position inside the AVI rectangle.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

GRAVITY = 9.81
"""Gravitational acceleration (m/s²)."""


def _f(x):
    """A dynamic floating-point leaf (keeps the default JAX float dtype)."""
    return jnp.asarray(x, dtype=float)


class Suspension(eqx.Module):
    """Primary suspension, per corner (the same on both sides of an axle)."""

    k_front: jax.Array = eqx.field(converter=_f, default=24e3)
    """Front spring stiffness per corner (N/m)."""
    c_front: jax.Array = eqx.field(converter=_f, default=4200.0)
    """Front damping per corner (N s/m)."""
    k_rear: jax.Array = eqx.field(converter=_f, default=88e3)
    """Rear spring stiffness per corner (N/m)."""
    c_rear: jax.Array = eqx.field(converter=_f, default=2500.0)
    """Rear damping per corner (N s/m)."""
    k_antiroll_front: jax.Array = eqx.field(converter=_f, default=0.0)
    """Front anti-roll bar, as a spring on the difference of the left and right suspension
    deflections (N/m). The paper's unassigned 20 kN/m row; 0 by default."""


class Tyres(eqx.Module):
    """Tyre vertical stiffness per wheel (rear: twin tyres). Tyre damping is neglected."""

    k_front: jax.Array = eqx.field(converter=_f, default=287e3)
    """Front tyre stiffness per wheel (N/m)."""
    k_rear: jax.Array = eqx.field(converter=_f, default=446e3)
    """Rear (twin) tyre stiffness per wheel (N/m)."""


class Body(eqx.Module):
    """The ambulance body *without* the patient compartment, and its wheels."""

    mass: jax.Array = eqx.field(converter=_f, default=2395.0)
    """Body mass without the compartment, M_b (kg)."""
    i_yy: jax.Array = eqx.field(converter=_f, default=3500.0)
    """Pitch inertia about the body's own CG (kg m²). Assumed."""
    i_xx: jax.Array = eqx.field(converter=_f, default=900.0)
    """Roll inertia about the body's own CG (kg m²). Assumed."""
    wheel_mass: jax.Array = eqx.field(converter=_f, default=60.0)
    """Unsprung mass of each wheel (kg)."""


class Compartment(eqx.Module):
    """The isolated patient compartment: a nominal shell plus point-mass payloads.

    The nominal compartment (shell, patient, stretcher, equipment) has its CG at the centre of
    the AVI rectangle shifted by (`cg_dx`, `cg_dy`). Payloads (e.g. a specialist who joins) are
    point masses at positions relative to the rectangle centre; the effective mass, CG and
    inertia follow by the parallel-axis theorem (`compartment_rigid_body`).
    """

    mass: jax.Array = eqx.field(converter=_f, default=1105.0)
    """Nominal compartment mass M_pc (kg): 925 shell + 80 patient + 20 stretcher + rest."""
    i_yy: jax.Array = eqx.field(converter=_f, default=1139.0)
    """Nominal pitch inertia about the nominal CG (kg m²)."""
    i_xx: jax.Array = eqx.field(converter=_f, default=524.0)
    """Nominal roll inertia about the nominal CG (kg m²)."""
    cg_dx: jax.Array = eqx.field(converter=_f, default=0.0)
    """Nominal CG offset forward of the AVI rectangle centre (m)."""
    cg_dy: jax.Array = eqx.field(converter=_f, default=0.0)
    """Nominal CG offset to the left of the AVI rectangle centre (m)."""
    payload_mass: jax.Array = eqx.field(converter=_f, default=(0.0,))
    """Payload point masses (kg), shape (k,). The default is one empty slot so that the nominal
    and a loaded case share one PyTree structure (and can be vmapped together)."""
    payload_dx: jax.Array = eqx.field(converter=_f, default=(0.0,))
    """Payload positions forward of the AVI rectangle centre (m), shape (k,)."""
    payload_dy: jax.Array = eqx.field(converter=_f, default=(0.0,))
    """Payload positions to the left of the AVI rectangle centre (m), shape (k,)."""


class AirSpring(eqx.Module):
    """Air spring of each AVI unit (paper Eq. 1), with level control, and its damping."""

    volume: jax.Array = eqx.field(converter=_f, default=0.00724994)
    """Air volume V0 (m³) (the paper prints mm³; the value is in m³)."""
    area: jax.Array = eqx.field(converter=_f, default=0.016587658)
    """Effective area A_c (m²)."""
    gamma: jax.Array = eqx.field(converter=_f, default=1.4)
    """Polytropic exponent γ (-)."""
    damping: jax.Array = eqx.field(converter=_f, default=10.0)
    """AVI damping C_a per unit (N s/m)."""


class Motor(eqx.Module):
    """Linear shaft motor of each AVI unit (Copley ServoTube XTB3808, paper Table 1)."""

    peak_force: jax.Array = eqx.field(converter=_f, default=1488.0)
    """Peak force (N); the simulated force saturates smoothly at this value."""
    continuous_force: jax.Array = eqx.field(converter=_f, default=232.1)
    """Continuous stall force (N): the thermal limit on the r.m.s. force."""
    max_speed: jax.Array = eqx.field(converter=_f, default=3.5)
    """Maximum speed (m/s)."""
    stroke_limit: jax.Array = eqx.field(converter=_f, default=0.075)
    """Usable AVI stroke either side of the static position (m): ±75 mm."""


class Geometry(eqx.Module):
    """Vehicle and AVI geometry in the front-axle frame."""

    wheelbase: jax.Array = eqx.field(converter=_f, default=4.36375)
    """Front axle to rear axle, a1 + b1 (m)."""
    a1: jax.Array = eqx.field(converter=_f, default=3.281)
    """Combined CG (body + nominal compartment) behind the front axle (m)."""
    c1: jax.Array = eqx.field(converter=_f, default=0.712)
    """Combined CG to the right wheels (m)."""
    d1: jax.Array = eqx.field(converter=_f, default=0.714)
    """Combined CG to the left wheels (m). The track is c1 + d1."""
    avi_front: jax.Array = eqx.field(converter=_f, default=1.406)
    """Front row of AVI mounts behind the front axle (m)."""
    avi_length: jax.Array = eqx.field(converter=_f, default=2.9595)
    """Length of the AVI rectangle, front row to rear row (m)."""
    avi_width: jax.Array = eqx.field(converter=_f, default=1.441)
    """Width of the AVI rectangle, left to right mounts (m)."""
    avi_y: jax.Array = eqx.field(converter=_f, default=0.0)
    """Lateral position of the AVI rectangle centre, positive left (m)."""
    footprint_margin: jax.Array = eqx.field(converter=_f, default=0.1)
    """How far AVI mounts may lie beyond the wheelbase and the track (m): the body floor
    overhangs the wheel centres. The paper's rectangle reaches 1.75 mm behind the rear axle and
    7.5 mm outside the track on each side."""

    @property
    def track(self):
        """Track width (m)."""
        return self.c1 + self.d1


class Patient(eqx.Module):
    """Where the lying patient is evaluated for comfort (on the compartment floor)."""

    pelvis_dx: jax.Array = eqx.field(converter=_f, default=0.0)
    """Pelvis position forward of the nominal compartment CG (m)."""
    pelvis_dy: jax.Array = eqx.field(converter=_f, default=0.0)
    """Pelvis position to the left of the nominal compartment CG (m)."""
    head_dx: jax.Array = eqx.field(converter=_f, default=0.8)
    """Head position forward of the pelvis (m) (the patient lies head forward)."""


class Params(eqx.Module):
    """All physical parameters of the ambulance with its AVI-isolated compartment.

    `Params()` gives the paper's values (see the module docstring for the readings taken).
    """

    suspension: Suspension = Suspension()
    tyres: Tyres = Tyres()
    body: Body = Body()
    compartment: Compartment = Compartment()
    air_spring: AirSpring = AirSpring()
    motor: Motor = Motor()
    geometry: Geometry = Geometry()
    patient: Patient = Patient()
    gravity: jax.Array = eqx.field(converter=_f, default=GRAVITY)
    """Gravitational acceleration (m/s²), used for the air springs' static loads."""


def paper_defaults() -> Params:
    """The paper's parameter set (nominal load)."""
    return Params()


# ----------------------------------------------------------------------------------------------
# Rigid bodies and load cases


class RigidBody(eqx.Module):
    """Mass properties of a rigid body for vertical, pitch and roll motion (small angles).

    The inertias are about the body's own CG: ``i_yy = Σ m (x - x_g)²`` (pitch),
    ``i_xx = Σ m (y - y_g)²`` (roll) and the product ``i_xy = Σ m (x - x_g)(y - y_g)``, which
    couples pitch and roll when a payload sits off both axes.
    """

    mass: jax.Array
    """Mass (kg)."""
    x: jax.Array
    """CG x in the front-axle frame (m)."""
    y: jax.Array
    """CG y in the front-axle frame (m)."""
    i_yy: jax.Array
    """Pitch inertia about the CG (kg m²)."""
    i_xx: jax.Array
    """Roll inertia about the CG (kg m²)."""
    i_xy: jax.Array
    """Product of inertia about the CG (kg m²)."""


def combine(*bodies: RigidBody) -> RigidBody:
    """Rigidly join several bodies (parallel-axis theorem). Works on arrays of bodies too."""
    mass = sum(b.mass for b in bodies)
    x = sum(b.mass * b.x for b in bodies) / mass
    y = sum(b.mass * b.y for b in bodies) / mass
    i_yy = sum(b.i_yy + b.mass * (b.x - x) ** 2 for b in bodies)
    i_xx = sum(b.i_xx + b.mass * (b.y - y) ** 2 for b in bodies)
    i_xy = sum(b.i_xy + b.mass * (b.x - x) * (b.y - y) for b in bodies)
    return RigidBody(mass, x, y, i_yy, i_xx, i_xy)


def avi_centre(params: Params):
    """Centre of the AVI rectangle ``(x, y)`` in the front-axle frame (m)."""
    g = params.geometry
    return -(g.avi_front + 0.5 * g.avi_length), g.avi_y


def patient_points(params: Params):
    """Pelvis and head positions ``(x, y)``, each of shape (2,), in the front-axle frame (m).

    They are fixed to the compartment floor at the *nominal* compartment CG (plus the
    `Patient` offsets), so a payload does not move the patient."""
    nominal = nominal_compartment_rigid_body(params)
    p = params.patient
    xp = nominal.x + p.pelvis_dx
    yp = nominal.y + p.pelvis_dy
    return jnp.stack([xp, xp + p.head_dx]), jnp.stack([yp, yp])


def avi_mounts(params: Params):
    """AVI mount positions ``(x, y)``, each of shape (4,), in the order FL, FR, RL, RR (m)."""
    g = params.geometry
    xf = -g.avi_front
    xr = -(g.avi_front + g.avi_length)
    yl = g.avi_y + 0.5 * g.avi_width
    yr = g.avi_y - 0.5 * g.avi_width
    return jnp.stack([xf, xf, xr, xr]), jnp.stack([yl, yr, yl, yr])


def wheel_positions(params: Params):
    """Wheel contact positions ``(x, y)``, each of shape (4,), FL, FR, RL, RR (m)."""
    g = params.geometry
    zero = jnp.zeros_like(g.wheelbase)
    half = 0.5 * g.track
    x = jnp.stack([zero, zero, -g.wheelbase, -g.wheelbase])
    y = jnp.stack([half, -half, half, -half])
    return x, y


def nominal_compartment_rigid_body(params: Params) -> RigidBody:
    """The compartment without payload."""
    c = params.compartment
    xc, yc = avi_centre(params)
    zero = jnp.zeros_like(c.mass)
    return RigidBody(c.mass, xc + c.cg_dx, yc + c.cg_dy, c.i_yy, c.i_xx, zero)


def compartment_rigid_body(params: Params) -> RigidBody:
    """The compartment with its payload point masses (the load the AVI units carry)."""
    c = params.compartment
    xc, yc = avi_centre(params)
    nominal = nominal_compartment_rigid_body(params)
    m = c.payload_mass
    px = xc + c.payload_dx
    py = yc + c.payload_dy
    mass = nominal.mass + jnp.sum(m)
    x = (nominal.mass * nominal.x + jnp.sum(m * px)) / mass
    y = (nominal.mass * nominal.y + jnp.sum(m * py)) / mass
    i_yy = nominal.i_yy + nominal.mass * (nominal.x - x) ** 2 + jnp.sum(m * (px - x) ** 2)
    i_xx = nominal.i_xx + nominal.mass * (nominal.y - y) ** 2 + jnp.sum(m * (py - y) ** 2)
    i_xy = nominal.mass * (nominal.x - x) * (nominal.y - y) + jnp.sum(m * (px - x) * (py - y))
    return RigidBody(mass, x, y, i_yy, i_xx, i_xy)


def body_rigid_body(params: Params) -> RigidBody:
    """The body without the compartment; its CG is placed so that body + *nominal* compartment
    have the combined CG of the paper's Table 2 (``a1``, ``c1``, ``d1``)."""
    g = params.geometry
    b = params.body
    nominal = nominal_compartment_rigid_body(params)
    x_tot = -g.a1
    y_tot = 0.5 * (g.c1 - g.d1)  # = track/2 - d1
    m_tot = b.mass + nominal.mass
    x = (m_tot * x_tot - nominal.mass * nominal.x) / b.mass
    y = (m_tot * y_tot - nominal.mass * nominal.y) / b.mass
    zero = jnp.zeros_like(b.mass)
    return RigidBody(b.mass, x, y, b.i_yy, b.i_xx, zero)


def with_payload(params: Params, mass, dx, dy) -> Params:
    """Replace the compartment payload by point masses `mass` (kg) at `dx` forward and `dy` left
    of the AVI rectangle centre (m). Scalars or arrays of equal shape (k,)."""
    mass, dx, dy = (jnp.atleast_1d(_f(v)) for v in (mass, dx, dy))
    if not (mass.shape == dx.shape == dy.shape) or mass.ndim != 1:
        raise ValueError(
            f"with_payload: mass, dx and dy must be scalars or 1-D arrays of one shape; got "
            f"{mass.shape}, {dx.shape}, {dy.shape}."
        )
    comp = params.compartment
    comp = eqx.tree_at(lambda c: (c.payload_mass, c.payload_dx, c.payload_dy), comp,
                       (mass, dx, dy))
    return eqx.tree_at(lambda p: p.compartment, params, comp)


TABLE5_ADDED_MASS = 78.0
"""The specialist of the paper's Table 5 (kg): 1183 − 1105."""
TABLE5_CG_SHIFT = (0.03975, -0.0239)
"""CG shift of the loaded compartment, (forward, left) (m), read from Table 5's arms."""


def table5(params: Params | None = None) -> Params:
    """The paper's Table 5 load case ("a specialist joins"): a 78 kg point mass placed so that
    the compartment CG (1183 kg) moves 39.75 mm forward and 23.9 mm to the right."""
    params = Params() if params is None else params
    m0 = params.compartment.mass
    m = TABLE5_ADDED_MASS
    total = m0 + m
    dx = TABLE5_CG_SHIFT[0] * total / m
    dy = TABLE5_CG_SHIFT[1] * total / m
    return with_payload(params, m, dx, dy)


LOAD_CASES = ("nominal", "table5")


def load_case(name: str, params: Params | None = None) -> Params:
    """A named load case: ``"nominal"`` or ``"table5"``."""
    params = Params() if params is None else params
    if name == "nominal":
        return params
    if name == "table5":
        return table5(params)
    raise ValueError(f"unknown load case {name!r}; choose one of {', '.join(LOAD_CASES)}.")


def air_spring_loads(params: Params):
    """Static load carried by each air spring under level control, FL, FR, RL, RR (N).

    The compartment weight is split bilinearly from its CG position in the AVI rectangle: this
    distribution balances the weight and both moments, and it is the one a levelling valve per
    corner settles to when the rectangle's corners support a rigid floor evenly.
    """
    g = params.geometry
    comp = compartment_rigid_body(params)
    xm, ym = avi_mounts(params)
    s = (comp.x - xm[2]) / g.avi_length  # fraction of the way from the rear row to the front
    t = (comp.y - ym[1]) / g.avi_width  # fraction of the way from the right side to the left
    w = comp.mass * params.gravity
    return w * jnp.stack([s * t, s * (1 - t), (1 - s) * t, (1 - s) * (1 - t)])


def air_spring_stiffness(params: Params):
    """Air-spring stiffness of each AVI unit, FL, FR, RL, RR (N/m): ``γ F_s A_c / V0``."""
    a = params.air_spring
    return a.gamma * air_spring_loads(params) * a.area / a.volume


# ----------------------------------------------------------------------------------------------
# Validation


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _values(x):
    return np.asarray(x, dtype=float).ravel()


def _check(name, value, *, low=None, high=None, low_open=False, allowed=None):
    if not _is_concrete(value):
        return
    v = _values(value)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} = {value} is not finite; give a finite number ({allowed}).")
    bad = np.zeros(v.shape, bool)
    if low is not None:
        bad |= (v <= low) if low_open else (v < low)
    if high is not None:
        bad |= v > high
    if np.any(bad):
        raise ValueError(f"{name} = {np.asarray(value).tolist()} is out of range; it must be {allowed}.")


def validate(params: Params) -> Params:
    """Check that `params` describes a physical vehicle; raise `ValueError` naming the field and
    its allowed range otherwise. Traced (abstract) values are skipped, so this is safe to call
    inside `jax.jit`; call it on concrete values before heavy compute. Returns `params`."""
    if not isinstance(params, Params):
        raise TypeError(f"expected ambujax.Params, got {type(params).__name__}.")
    pos = dict(low=0.0, low_open=True, allowed="> 0")
    nonneg = dict(low=0.0, allowed=">= 0")
    s, t, b, c, a, m, g = (params.suspension, params.tyres, params.body, params.compartment,
                           params.air_spring, params.motor, params.geometry)
    for name, v, rule in [
        ("suspension.k_front", s.k_front, pos), ("suspension.k_rear", s.k_rear, pos),
        ("suspension.c_front", s.c_front, nonneg), ("suspension.c_rear", s.c_rear, nonneg),
        ("suspension.k_antiroll_front", s.k_antiroll_front, nonneg),
        ("tyres.k_front", t.k_front, pos), ("tyres.k_rear", t.k_rear, pos),
        ("body.mass", b.mass, pos), ("body.i_yy", b.i_yy, pos), ("body.i_xx", b.i_xx, pos),
        ("body.wheel_mass", b.wheel_mass, pos),
        ("compartment.mass", c.mass, pos), ("compartment.i_yy", c.i_yy, pos),
        ("compartment.i_xx", c.i_xx, pos), ("compartment.payload_mass", c.payload_mass, nonneg),
        ("air_spring.volume", a.volume, pos), ("air_spring.area", a.area, pos),
        ("air_spring.gamma", a.gamma, dict(low=1.0, high=1.67, allowed="in [1, 1.67] "
                                           "(isothermal to adiabatic monatomic)")),
        ("air_spring.damping", a.damping, nonneg),
        ("motor.peak_force", m.peak_force, pos), ("motor.continuous_force", m.continuous_force, pos),
        ("motor.max_speed", m.max_speed, pos), ("motor.stroke_limit", m.stroke_limit, pos),
        ("geometry.wheelbase", g.wheelbase, pos), ("geometry.c1", g.c1, pos),
        ("geometry.d1", g.d1, pos), ("geometry.avi_length", g.avi_length, pos),
        ("geometry.avi_width", g.avi_width, pos), ("geometry.footprint_margin", g.footprint_margin,
                                                   nonneg),
        ("gravity", params.gravity, pos),
    ]:
        _check(name, v, **rule)
    if all(_is_concrete(v) for v in (c.payload_mass, c.payload_dx, c.payload_dy)):
        shapes = {np.shape(c.payload_mass), np.shape(c.payload_dx), np.shape(c.payload_dy)}
        if len(shapes) != 1 or np.ndim(c.payload_mass) != 1:
            raise ValueError(
                "compartment.payload_mass, payload_dx and payload_dy must be 1-D arrays of one "
                f"shape; got {[np.shape(v) for v in (c.payload_mass, c.payload_dx, c.payload_dy)]}."
            )
    leaves = [g.wheelbase, g.a1, g.avi_front, g.avi_length, g.avi_width, g.avi_y, g.c1, g.d1,
              g.footprint_margin]
    if all(_is_concrete(v) for v in leaves):
        _check("geometry.a1", g.a1, low=0.0, high=float(np.max(_values(g.wheelbase))),
               allowed=f"in [0, wheelbase = {np.asarray(g.wheelbase).tolist()}] m (the combined "
               "CG lies between the axles)")
        margin = _values(g.footprint_margin)
        front = -_values(g.avi_front)
        rear = -_values(g.avi_front) - _values(g.avi_length)
        if np.any(front > margin) or np.any(rear < -_values(g.wheelbase) - margin):
            raise ValueError(
                "the AVI rectangle lies outside the wheelbase: its rows are at x = "
                f"{front.tolist()} and {rear.tolist()} m, the axles at 0 and "
                f"{(-_values(g.wheelbase)).tolist()} m (footprint_margin "
                f"{margin.tolist()} m); change geometry.avi_front or geometry.avi_length."
            )
        half_track = 0.5 * (_values(g.c1) + _values(g.d1))
        ymax = np.abs(_values(g.avi_y)) + 0.5 * _values(g.avi_width)
        if np.any(ymax > half_track + margin):
            raise ValueError(
                f"the AVI rectangle lies outside the track: its mounts reach |y| = {ymax.tolist()} m, "
                f"the wheels are at |y| = {half_track.tolist()} m (footprint_margin "
                f"{margin.tolist()} m); change geometry.avi_width or geometry.avi_y."
            )
    if all(_is_concrete(v) for v in jax.tree_util.tree_leaves(params)):
        with jax.ensure_compile_time_eval():  # concrete values stay concrete inside a jit trace
            comp = compartment_rigid_body(params)
            xc, yc = avi_centre(params)
            sx = np.asarray((comp.x - xc) / g.avi_length)
            sy = np.asarray((comp.y - yc) / g.avi_width)
        if np.any(np.abs(sx) >= 0.5) or np.any(np.abs(sy) >= 0.5):
            raise ValueError(
                "the loaded compartment's CG lies outside the AVI rectangle (offset "
                f"{np.asarray(comp.x - xc).tolist()} m forward, {np.asarray(comp.y - yc).tolist()} m "
                "left of its centre): the four air springs cannot carry it; move the payload "
                "(compartment.payload_dx / payload_dy) or the nominal CG (cg_dx / cg_dy) inwards."
            )
    return params


def describe(params: Params) -> dict:
    """Derived quantities as plain floats, for reports and the CLI."""
    body = body_rigid_body(params)
    comp = compartment_rigid_body(params)
    ka = air_spring_stiffness(params)
    return {
        "body_cg_x_m": float(body.x),
        "body_cg_y_m": float(body.y),
        "compartment_mass_kg": float(comp.mass),
        "compartment_cg_x_m": float(comp.x),
        "compartment_cg_y_m": float(comp.y),
        "compartment_i_yy_kgm2": float(comp.i_yy),
        "compartment_i_xx_kgm2": float(comp.i_xx),
        "compartment_i_xy_kgm2": float(comp.i_xy),
        "air_spring_stiffness_N_per_m": [float(k) for k in ka],
        "air_spring_heave_frequency_hz": float(
            math.sqrt(float(jnp.sum(ka)) / float(comp.mass)) / (2 * math.pi)
        ),
    }
