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

import dataclasses
import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _xla
from ._checks import (FINITE, NONNEGATIVE, POSITIVE, Range, concrete_call, fmt, is_traced,
                      message)

GRAVITY = 9.81
"""Gravitational acceleration (m/s²)."""


def _f(x):
    """A dynamic floating-point leaf (keeps the default JAX float dtype)."""
    return jnp.asarray(x, dtype=float)


_SET_BY_LOAD = "set per scenario by its load case (change the scenarios)"

PAYLOAD_RATING = 1000.0
"""The compartment's rated payload (kg): what its floor and the AVI units may carry beyond the
nominal compartment (four attendants and their equipment; the operating envelope's 0–400 kg lies
well inside it). The plausibility limit of the payloads, one by one and together."""

GAMMA_RANGE = Range(1.0, 1.67)
"""Allowed polytropic exponent of the air springs: isothermal (1) to adiabatic monatomic (1.67)."""


def _field(default, rule: Range, unit: str, label: str, *, magnitude: float | None = None,
           set_by: str | None = None, plausible: tuple[Range, str] | None = None):
    """A dynamic float field with its metadata: allowed range, unit and a short label; for a
    parameter that is zero by default, the `magnitude` of a typical nonzero value (its unit: the
    sensitivity report's finite-difference step); for one that is not a property of the vehicle,
    what sets it (`set_by`: sensitivity reports skip it and say why); where the mathematical
    range admits values no such vehicle has, its `plausible` range and why (`(Range, reason)`:
    a 1000 t compartment is positive, but is a typo). This is the one place a parameter's
    ranges, unit and these facts are defined: `validate`, the error messages, the design space,
    sweeps and sensitivity reports read them (`field_info`); the docstring under each field says
    what it means."""
    return eqx.field(converter=_f, default=default,
                     metadata={"range": rule, "unit": unit, "label": label,
                               "magnitude": magnitude, "set_by": set_by,
                               "plausible": plausible})


class Suspension(eqx.Module):
    """Primary suspension, per corner (the same on both sides of an axle)."""

    k_front: jax.Array = _field(24e3, POSITIVE, "N/m", "front suspension stiffness per corner")
    """Front spring stiffness per corner (N/m)."""
    c_front: jax.Array = _field(4200.0, NONNEGATIVE, "N s/m", "front suspension damping per corner")
    """Front damping per corner (N s/m)."""
    k_rear: jax.Array = _field(88e3, POSITIVE, "N/m", "rear suspension stiffness per corner")
    """Rear spring stiffness per corner (N/m)."""
    c_rear: jax.Array = _field(2500.0, NONNEGATIVE, "N s/m", "rear suspension damping per corner")
    """Rear damping per corner (N s/m)."""
    k_antiroll_front: jax.Array = _field(0.0, NONNEGATIVE, "N/m", "front anti-roll stiffness",
                                         magnitude=20e3)
    """Front anti-roll bar, as a spring on the difference of the left and right suspension
    deflections (N/m). The paper's unassigned 20 kN/m row; 0 by default."""


class Tyres(eqx.Module):
    """Tyre vertical stiffness per wheel (rear: twin tyres). Tyre damping is neglected."""

    k_front: jax.Array = _field(287e3, POSITIVE, "N/m", "front tyre stiffness per wheel")
    """Front tyre stiffness per wheel (N/m)."""
    k_rear: jax.Array = _field(446e3, POSITIVE, "N/m", "rear twin-tyre stiffness per wheel")
    """Rear twin-tyre stiffness per wheel (N/m)."""


class Body(eqx.Module):
    """The ambulance body *without* the patient compartment, and its wheels."""

    mass: jax.Array = _field(2395.0, POSITIVE, "kg", "body mass without the compartment",
                             plausible=(Range(0.0, 40e3, low_open=True),
                                        "a road vehicle's body: at most a 40 t truck's"))
    """Body mass without the compartment, M_b (kg)."""
    i_yy: jax.Array = _field(3500.0, POSITIVE, "kg m²", "body pitch inertia")
    """Pitch inertia about the body's own CG (kg m²). Assumed."""
    i_xx: jax.Array = _field(900.0, POSITIVE, "kg m²", "body roll inertia")
    """Roll inertia about the body's own CG (kg m²). Assumed."""
    wheel_mass: jax.Array = _field(60.0, POSITIVE, "kg", "unsprung mass per wheel",
                                   plausible=(Range(0.0, 1000.0, low_open=True),
                                              "one wheel with its axle share: under 1 t"))
    """Unsprung mass of each wheel (kg)."""


class Compartment(eqx.Module):
    """The isolated patient compartment: a nominal shell plus point-mass payloads.

    The nominal compartment (shell, patient, stretcher, equipment) has its CG at the centre of
    the AVI rectangle shifted by (`cg_dx`, `cg_dy`). Payloads (e.g. a specialist who joins) are
    point masses at positions relative to the rectangle centre; the effective mass, CG and
    inertia follow by the parallel-axis theorem (`compartment_rigid_body`).
    """

    mass: jax.Array = _field(1105.0, POSITIVE, "kg", "nominal compartment mass",
                             plausible=(Range(0.0, 10e3, low_open=True),
                                        "a patient compartment on four AVI units: under 10 t"))
    """Nominal compartment mass M_pc (kg): 925 shell + 80 patient + 20 stretcher + rest."""
    i_yy: jax.Array = _field(1139.0, POSITIVE, "kg m²", "nominal compartment pitch inertia")
    """Nominal pitch inertia about the nominal CG (kg m²)."""
    i_xx: jax.Array = _field(524.0, POSITIVE, "kg m²", "nominal compartment roll inertia")
    """Nominal roll inertia about the nominal CG (kg m²)."""
    cg_dx: jax.Array = _field(0.0, FINITE, "m", "compartment CG forward of the AVI centre")
    """Nominal CG offset forward of the AVI rectangle centre (m)."""
    cg_dy: jax.Array = _field(0.0, FINITE, "m", "compartment CG left of the AVI centre")
    """Nominal CG offset to the left of the AVI rectangle centre (m)."""
    payload_mass: jax.Array = _field((0.0,), NONNEGATIVE, "kg", "payload point mass",
                                     set_by=_SET_BY_LOAD,
                                     plausible=(Range(0.0, PAYLOAD_RATING),
                                                "the compartment's rated payload, "
                                                "ambujax.params.PAYLOAD_RATING"))
    """Payload point masses (kg), shape (k,). The default is one empty slot so that the nominal
    and a loaded case share one PyTree structure (and can be vmapped together)."""
    payload_dx: jax.Array = _field((0.0,), FINITE, "m", "payload forward of the AVI centre",
                              set_by=_SET_BY_LOAD)
    """Payload positions forward of the AVI rectangle centre (m), shape (k,)."""
    payload_dy: jax.Array = _field((0.0,), FINITE, "m", "payload left of the AVI centre",
                              set_by=_SET_BY_LOAD)
    """Payload positions to the left of the AVI rectangle centre (m), shape (k,)."""


class AirSpring(eqx.Module):
    """Air spring of each AVI unit (paper Eq. 1), with level control, and its damping."""

    volume: jax.Array = _field(0.00724994, POSITIVE, "m³", "air-spring volume V0",
                               plausible=(Range(0.0, 1.0, low_open=True),
                                          "an air spring with its reservoir: under 1000 L"))
    """Air volume V0 (m³) (the paper prints mm³; the value is in m³)."""
    area: jax.Array = _field(0.016587658, POSITIVE, "m²", "air-spring effective area A_c",
                             plausible=(Range(0.0, 1.0, low_open=True),
                                        "an air spring's effective area: under 1 m²"))
    """Effective area A_c (m²)."""
    gamma: jax.Array = _field(1.4, GAMMA_RANGE, "-", "air-spring polytropic exponent")
    """Polytropic exponent γ (-)."""
    damping: jax.Array = _field(10.0, NONNEGATIVE, "N s/m", "AVI damping C_a per unit")
    """AVI damping C_a per unit (N s/m)."""
    stiffness_factor: jax.Array = _field(1.0, POSITIVE, "-", "air-spring stiffness factor")
    """Factor on the levelled stiffness ``γ F_s A_c / V0`` (-): 1 as designed. Pressure and
    temperature drift and the bellows' effective area move the true rate away from the design
    value; the controllers, designed on the nominal parameters, do not know it (the uncertainty
    set of `ambujax.design.uncertainty` draws it from ±30 %)."""


class Motor(eqx.Module):
    """Linear shaft motor of each AVI unit (Copley ServoTube XTB3808, paper Table 1)."""

    peak_force: jax.Array = _field(1488.0, POSITIVE, "N", "motor peak force")
    """Peak force (N); the simulated force saturates smoothly at this value."""
    continuous_force: jax.Array = _field(232.1, POSITIVE, "N", "motor continuous force")
    """Continuous stall force (N): the thermal limit on the r.m.s. force."""
    max_speed: jax.Array = _field(3.5, POSITIVE, "m/s", "motor maximum speed")
    """Maximum speed (m/s)."""
    stroke_limit: jax.Array = _field(0.075, POSITIVE, "m", "AVI stroke limit")
    """Usable AVI stroke either side of the static position (m): ±75 mm."""


class Geometry(eqx.Module):
    """Vehicle and AVI geometry in the front-axle frame."""

    wheelbase: jax.Array = _field(4.36375, POSITIVE, "m", "wheelbase")
    """Front axle to rear axle, a1 + b1 (m)."""
    a1: jax.Array = _field(3.281, FINITE, "m", "combined CG behind the front axle")
    """Combined CG (body + nominal compartment) behind the front axle (m)."""
    c1: jax.Array = _field(0.712, POSITIVE, "m", "combined CG to the right wheels")
    """Combined CG to the right wheels (m)."""
    d1: jax.Array = _field(0.714, POSITIVE, "m", "combined CG to the left wheels")
    """Combined CG to the left wheels (m). The track is c1 + d1."""
    avi_front: jax.Array = _field(1.406, FINITE, "m", "front AVI row behind the front axle")
    """Front row of AVI mounts behind the front axle (m)."""
    avi_length: jax.Array = _field(2.9595, POSITIVE, "m", "AVI rectangle length")
    """Length of the AVI rectangle, front row to rear row (m)."""
    avi_width: jax.Array = _field(1.441, POSITIVE, "m", "AVI rectangle width")
    """Width of the AVI rectangle, left to right mounts (m)."""
    avi_y: jax.Array = _field(0.0, FINITE, "m", "AVI rectangle centre, left of the centre line")
    """Lateral position of the AVI rectangle centre, positive left (m)."""
    footprint_margin: jax.Array = _field(0.1, NONNEGATIVE, "m", "AVI footprint margin")
    """How far AVI mounts may lie beyond the wheelbase and the track (m): the body floor
    overhangs the wheel centres. The paper's rectangle reaches 1.75 mm behind the rear axle and
    7.5 mm outside the track on each side."""

    @property
    def track(self):
        """Track width (m)."""
        return self.c1 + self.d1


class Patient(eqx.Module):
    """Where the lying patient is evaluated for comfort (on the compartment floor)."""

    pelvis_dx: jax.Array = _field(0.0, FINITE, "m", "pelvis forward of the compartment CG")
    """Pelvis position forward of the nominal compartment CG (m)."""
    pelvis_dy: jax.Array = _field(0.0, FINITE, "m", "pelvis left of the compartment CG")
    """Pelvis position to the left of the nominal compartment CG (m)."""
    head_dx: jax.Array = _field(0.8, FINITE, "m", "head forward of the pelvis")
    """Head position forward of the pelvis (m) (the patient lies head forward)."""


class Params(eqx.Module):
    """All physical parameters of the ambulance with its AVI-isolated compartment.

    `Params()` gives the paper's values (see the module docstring for the readings taken).
    """

    suspension: Suspension = eqx.field(default_factory=Suspension)
    tyres: Tyres = eqx.field(default_factory=Tyres)
    body: Body = eqx.field(default_factory=Body)
    compartment: Compartment = eqx.field(default_factory=Compartment)
    air_spring: AirSpring = eqx.field(default_factory=AirSpring)
    motor: Motor = eqx.field(default_factory=Motor)
    geometry: Geometry = eqx.field(default_factory=Geometry)
    patient: Patient = eqx.field(default_factory=Patient)
    gravity: jax.Array = _field(GRAVITY, POSITIVE, "m/s²", "gravitational acceleration")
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
    """Air-spring stiffness of each AVI unit, FL, FR, RL, RR (N/m): ``f γ F_s A_c / V0`` (``f``
    the `AirSpring.stiffness_factor`, 1 as designed)."""
    a = params.air_spring
    return a.stiffness_factor * a.gamma * air_spring_loads(params) * a.area / a.volume


# ----------------------------------------------------------------------------------------------
# Validation

PATIENT_FLOOR = "the AVI rectangle"
"""Where the patient's pelvis and head may be evaluated: on the compartment floor, taken as the
AVI rectangle (the compartment is 2.96 × 1.44 m, the rectangle 2.96 × 1.44 m)."""

_SECTIONS = ("suspension", "tyres", "body", "compartment", "air_spring", "motor", "geometry",
             "patient")


def _declared(params: "Params", key: str):
    """``(name, value, metadata)`` of every field of `params` whose metadata has `key` set."""
    for section in (*_SECTIONS, None):
        module = params if section is None else getattr(params, section)
        for f in dataclasses.fields(module):
            if f.metadata.get(key) is not None:
                name = f.name if section is None else f"{section}.{f.name}"
                yield name, getattr(module, f.name), f.metadata


def field_rules(params: "Params") -> list[tuple[str, jax.Array, Range, str]]:
    """Every ranged field of `params` as ``(name, value, rule, unit)``, e.g.
    ``("air_spring.volume", V0, POSITIVE, "m³")``: the rules declared on the fields."""
    return [(name, v, m["range"], m["unit"]) for name, v, m in _declared(params, "range")]


def plausibility_rules(params: "Params") -> list:
    """Every field of `params` with a plausible range as ``(name, value, (rule, reason),
    unit)``: the values no such vehicle has although they are mathematically allowed
    (`_field`'s `plausible`). `validate` refuses them, naming the field and the reason."""
    return [(name, v, m["plausible"], m["unit"]) for name, v, m in _declared(params, "plausible")]


def _implausible(name, value, rule: Range, unit: str, why: str) -> str:
    return (f"{name} = {fmt(np.asarray(value, dtype=float))} {unit} is not plausible: it must be "
            f"{rule.text(unit)} ({why}); a typo, or check the units (SI).")


def field_info(name: str) -> dict:
    """The metadata of the `Params` field at path `name` (e.g. ``"air_spring.volume"``):
    ``{"range": Range, "unit": str, "label": str, "magnitude": float | None, "set_by": str |
    None, "plausible": (Range, str) | None, "default": float}`` (see `_field`; ``default`` is
    the paper's value as declared).
    `ValueError` if `name` is not a field."""
    parts = name.split(".") if isinstance(name, str) else []
    cls = Params
    for i, part in enumerate(parts):
        fields = {f.name: f for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) \
            else {}
        f = fields.get(part)
        if f is None:
            break
        if i == len(parts) - 1 and "range" in f.metadata:
            return {**{k: f.metadata[k] for k in ("range", "unit", "label", "magnitude",
                                                  "set_by", "plausible")},
                    "default": f.default}
        cls = (f.default_factory if isinstance(f.default_factory, type)
               else type(f.default) if f.default is not dataclasses.MISSING else None)
    raise ValueError(f"{name!r} is not a parameter of ambujax.Params; the parameters are "
                     f"{', '.join(leaf_names())}.")


@functools.lru_cache(maxsize=1)
def _leaf_names() -> tuple:
    return tuple(name for name, *_ in field_rules(Params()))


def leaf_names() -> tuple:
    """The paths of every parameter of `Params`, e.g. ``"suspension.k_front"``."""
    return _leaf_names()


def get_path(params: "Params", name: str):
    """The leaf of `params` at path `name` (``"air_spring.volume"``); `ValueError` if `name` is
    not a parameter."""
    if name not in leaf_names():
        field_info(name)  # raises, listing the parameters
    obj = params
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


def set_path(params: "Params", name: str, value) -> "Params":
    """`params` with the leaf at path `name` replaced by `value` (a float array of the leaf's
    shape; works on traced values)."""
    leaf = get_path(params, name)
    value = jnp.asarray(value, dtype=jnp.result_type(leaf))
    if value.shape != jnp.shape(leaf):
        raise ValueError(f"{name} has shape {jnp.shape(leaf)}; the value given has shape "
                         f"{value.shape}.")
    parts = name.split(".")

    def where(p):
        for part in parts:
            p = getattr(p, part)
        return p

    return eqx.tree_at(where, params, value)


def _violations(params: "Params"):
    """Every rule of a physical vehicle as ``(bad, message)``: `bad` a boolean array (JAX, so
    that it can be evaluated on traced values too), `message()` the error text (concrete values
    only). The one list that `validate` (concrete) and `is_valid` (traced) both read."""
    out = []
    for name, v, rule, unit in field_rules(params):
        out.append((rule.bad(v, jnp), functools.partial(message, name, v, rule, unit)))
    for name, v, (rule, why), unit in plausibility_rules(params):
        out.append((rule.bad(v, jnp) & jnp.isfinite(v), functools.partial(
            _implausible, name, v, rule, unit, why)))
    pay = params.compartment.payload_mass
    out.append((jnp.sum(pay) > PAYLOAD_RATING, lambda: (
        f"compartment.payload_mass = {fmt(pay)} kg adds up to {fmt(jnp.sum(pay))} kg, above the "
        f"compartment's rated payload PAYLOAD_RATING = {fmt(PAYLOAD_RATING)} kg; a typo, or "
        "a vehicle that is not this one (check the units: kg).")))
    g = params.geometry
    wb = g.wheelbase
    out.append(((g.a1 < 0) | (g.a1 > wb), lambda: (
        f"geometry.a1 = {fmt(g.a1)} m is out of range; it must be in [0, wheelbase = "
        f"{fmt(wb)}] m (the combined CG lies between the axles).")))
    front = -g.avi_front
    rear = -g.avi_front - g.avi_length
    out.append(((front > g.footprint_margin) | (rear < -wb - g.footprint_margin), lambda: (
        f"the AVI rectangle lies outside the wheelbase: its rows are at x = {fmt(front)} and "
        f"{fmt(rear)} m, the axles at 0 and {fmt(-wb)} m (geometry.footprint_margin "
        f"{fmt(g.footprint_margin)} m); change geometry.avi_front or geometry.avi_length.")))
    half_track = 0.5 * (g.c1 + g.d1)
    ymax = jnp.abs(g.avi_y) + 0.5 * g.avi_width
    out.append((ymax > half_track + g.footprint_margin, lambda: (
        f"the AVI rectangle lies outside the track: its mounts reach |y| = {fmt(ymax)} m, the "
        f"wheels are at |y| = {fmt(half_track)} m (geometry.footprint_margin "
        f"{fmt(g.footprint_margin)} m); change geometry.avi_width or geometry.avi_y.")))
    comp = compartment_rigid_body(params)
    xc, yc = avi_centre(params)
    sx, sy = (comp.x - xc) / g.avi_length, (comp.y - yc) / g.avi_width
    out.append(((jnp.abs(sx) >= 0.5) | (jnp.abs(sy) >= 0.5), lambda: (
        f"the loaded compartment's CG lies outside the AVI rectangle (offset {fmt(comp.x - xc)} m "
        f"forward, {fmt(comp.y - yc)} m left of its centre): the four air springs cannot carry "
        "it; move the payload (compartment.payload_dx / payload_dy) or the nominal CG "
        "(compartment.cg_dx / cg_dy) inwards.")))
    px, py = patient_points(params)
    off_x, off_y = px - xc, py - yc
    out.append(((jnp.abs(off_x) > 0.5 * g.avi_length) | (jnp.abs(off_y) > 0.5 * g.avi_width),
                lambda: (
        f"the patient's pelvis and head (at {fmt(off_x)} m forward and {fmt(off_y)} m left of "
        f"the AVI rectangle centre) must lie on the compartment floor ({PATIENT_FLOOR}, "
        f"±{fmt(0.5 * g.avi_length)} m by ±{fmt(0.5 * g.avi_width)} m); change "
        "patient.pelvis_dx / pelvis_dy / head_dx.")))
    return out


def _check_structure(params) -> None:
    if not isinstance(params, Params):
        raise TypeError(f"expected ambujax.Params, got {type(params).__name__}.")
    for name, v, _, _ in field_rules(params):
        if isinstance(v, bool) or not (isinstance(v, (int, float)) or (
                hasattr(v, "dtype") and jnp.issubdtype(v.dtype, jnp.number)
                and not jnp.issubdtype(v.dtype, jnp.complexfloating))):
            raise ValueError(f"{name} = {v!r} must be a real number (or an array of them).")
        if name.startswith("compartment.payload_"):
            if jnp.ndim(v) != 1:
                raise ValueError(f"{name} has shape {jnp.shape(v)}; the payloads are 1-D arrays "
                                 "of one shape (k,), one entry per point mass.")
        elif jnp.ndim(v) != 0:
            raise ValueError(f"{name} has shape {jnp.shape(v)}; it must be a scalar (a vmapped "
                             "batch of vehicles is validated before batching, one at a time).")
    c = params.compartment
    shapes = [jnp.shape(v) for v in (c.payload_mass, c.payload_dx, c.payload_dy)]
    if len(set(shapes)) != 1:
        raise ValueError("compartment.payload_mass, payload_dx and payload_dy must be 1-D arrays "
                         f"of one shape; got {shapes}.")


def validate(params: Params) -> Params:
    """Check that `params` describes a physical vehicle; raise `ValueError` naming the field, its
    value and its allowed range (or the fix) otherwise. Returns `params`.

    The rules: each field's range (declared on the field, `field_rules`), the combined CG between
    the axles, the AVI rectangle inside the wheelbase and track (± `geometry.footprint_margin`),
    the loaded compartment's CG strictly inside the AVI rectangle (the springs must carry it), and
    the patient on the compartment floor. Every field must be a scalar (the payloads 1-D arrays
    of one shape); NaN and infinities are refused.

    Values must be concrete: `validate` raises `TypeError` on a traced `params` (inside
    `jax.jit`, `jax.vmap` or `jax.grad`, where no value is known). Validate before
    transforming, or use `is_valid`, which works on traced values.
    """
    _check_structure(params)
    if is_traced(params):
        raise TypeError("ambujax.params.validate needs concrete values; under jax.jit/vmap/grad "
                        "use ambujax.params.is_valid (a traced boolean) instead.")
    broken = np.asarray(concrete_call(_broken, params))  # compiled once: fast when valid
    if np.any(broken):
        with jax.ensure_compile_time_eval():
            for bad, text in _violations(params):
                if np.any(np.asarray(bad)):
                    raise ValueError(text())
    return params


@_xla.jit
def _broken(params):
    return jnp.stack([jnp.any(bad) for bad, _ in _violations(params)])


def is_valid(params: Params) -> jax.Array:
    """Whether `params` meets every rule of `validate`, as a boolean JAX scalar; works on traced
    values (the simulator uses it to fail a ride, `STATUS_INVALID`, whose parameters are only
    known inside a transformation)."""
    _check_structure(params)
    return ~jnp.any(_broken(params))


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
