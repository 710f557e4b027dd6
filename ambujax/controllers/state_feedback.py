"""State feedback on the compartment design model: pole placement and LQR (the paper's §4.1).

**Which state.** "Full-state feedback" here means feedback of the full state of the compartment
design model (`ambujax.controllers.design_model`), ``x = [p, v]`` (6): the relative heave,
pitch and roll ``p`` of the compartment with respect to the body at the centre of the AVI
rectangle (m, rad), and the compartment's absolute velocity ``v`` there (m/s, rad/s). Both are
measured directly: ``p = to_modal(stroke)`` from the four hall encoders and
``v = to_modal(comp_velocity)`` from the compartment IMU. The paper's §4.1 placed the poles of
its full 20-state vehicle model; that is not realizable from the sensors, because the wheel
states and the absolute body displacements are not measured (a controller never sees the road).
The body velocity ``v_b = to_modal(body_velocity)`` enters the design model as a measured
disturbance, ``ẋ = A x + B τ + E v_b``; these controllers do not use it (``τ = −K x``).

The control is ``τ = −K x`` (3 virtual inputs: heave force N, pitch and roll moments N m),
allocated to the four motors by ``u = DesignModel.allocate(τ)`` (N, FL, FR, RL, RR).

**Where the gain is computed.** Both controllers hold only design variables (the design model
and the pole or weight parameters) as dynamic fields; `gain` computes ``K`` from them, and `init`
calls it once per simulation, before the sample loop, and carries ``K`` (3, 6) as the
controller's (constant) state, so `step` costs one small matrix–vector product. Hence ``K`` is
always consistent with the fields (also after `equinox.tree_at`), and `jax.grad` with respect to
the fields — or to anything they are built from, e.g. `from_params` inside the differentiated
function — flows through the gain computation, including the Riccati solve of `LQR` (implicit
differentiation, `ambujax._linalg.solve_continuous_are`). The price is that the constant gain
is recorded at every sample in ``Trajectory.controller_state`` (N, 3, 6).

**Design model values.** The gains use the *nominal* ``M, K, C`` of the design model (what the
designer believes); the simulated vehicle may carry another load (`ambujax.with_payload`), which
is how robustness to the Table 5 case is checked.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import params as P
from .._checks import POSITIVE, integer
from .._linalg import lqr_gain
from .base import Controller
from .._checks import is_traced
from .design_model import DesignModel, design_model
from .registry import ControllerSpec, Tunable, register

_AXES = "heave, pitch, roll"


def _axis_vector(owner, name, value):
    """A per-axis (3,) float array; a scalar is the same value on every axis."""
    v = jnp.asarray(value, dtype=float)
    if v.ndim == 0:
        v = jnp.broadcast_to(v, (3,))
    if v.shape != (3,):
        raise ValueError(
            f"{owner} {name} has shape {v.shape}; give a scalar or one value per axis "
            f"({_AXES}), shape (3,)."
        )
    return v


def _check_finite(owner, name, v):
    if not is_traced(v) and not np.all(np.isfinite(np.asarray(v))):
        raise ValueError(f"{owner} {name} = {np.asarray(v).tolist()} is not finite.")


def _weight(owner, name, value, *, definite):
    """A (3,) diagonal or (3, 3) symmetric weight; semidefinite, or definite if `definite`."""
    w = jnp.asarray(value, dtype=float)
    if w.ndim == 0:
        w = jnp.broadcast_to(w, (3,))
    if w.shape not in ((3,), (3, 3)):
        raise ValueError(
            f"{owner} {name} has shape {w.shape}; give one weight per axis ({_AXES}), shape "
            "(3,), or a symmetric (3, 3) matrix."
        )
    _check_finite(owner, name, w)
    if not is_traced(w):
        wn = np.asarray(w)
        kind = "positive definite" if definite else "positive semidefinite"
        if wn.ndim == 1:
            bad = np.any(wn <= 0) if definite else np.any(wn < 0)
            if bad:
                raise ValueError(
                    f"{owner} {name} = {wn.tolist()} must be {'> 0' if definite else '>= 0'} "
                    f"on every axis ({kind} weight)."
                )
        else:
            scale = max(float(np.max(np.abs(wn))), np.finfo(float).tiny)
            if np.max(np.abs(wn - wn.T)) > 1e-9 * scale:
                raise ValueError(f"{owner} {name} = {wn.tolist()} must be a symmetric matrix.")
            lam = np.linalg.eigvalsh(0.5 * (wn + wn.T))
            bad = lam[0] <= 1e-12 * scale if definite else lam[0] < -1e-12 * scale
            if bad:
                raise ValueError(
                    f"{owner} {name} must be {kind}; its eigenvalues are {lam.tolist()}."
                )
    return w


def _as_matrix(w):
    return jnp.diag(w) if w.ndim == 1 else 0.5 * (w + w.T)


def _check_design(owner, design):
    if not isinstance(design, DesignModel):
        raise TypeError(
            f"{owner} design must be an ambujax.controllers.design_model.DesignModel, got "
            f"{type(design).__name__}; build one with design_model(params) or use from_params."
        )


def design_state(design: DesignModel, meas):
    """The design-model state ``x = [p, v]`` (6,) from a `Measurement` (see module docstring)."""
    return jnp.concatenate([design.to_modal(meas.stroke), design.to_modal(meas.comp_velocity)])


def _axis_gain(design: DesignModel, omega, zeta):
    """``K = M [diag(ω²), diag(2ζω)] − [K_a, C_a]``: the closed loop becomes
    ``[[0, I], [−diag(ω²), −diag(2ζω)]]`` (see `PolePlacement`)."""
    target = jnp.concatenate([jnp.diag(omega ** 2), jnp.diag(2 * zeta * omega)], axis=1)
    return design.mass @ target - jnp.concatenate([design.stiffness, design.damping], axis=1)


class _StateFeedback(Controller):
    """Shared part: ``u = allocate(−K x)`` with the gain ``K`` carried as the state."""

    design: eqx.AbstractVar[DesignModel]

    @abc.abstractmethod
    def gain(self):
        """The feedback gain ``K`` (3, 6) of ``τ = −K x`` (N/m, N s/m, ... per axis)."""

    def closed_loop(self):
        """The design model's closed-loop matrix ``A − B K`` (6, 6) (with ``v_b = 0``)."""
        a, b, _ = self.design.state_space()
        return a - b @ self.gain()

    def init(self, dt):
        """The gain ``K`` (3, 6), computed once and carried (unchanged) as the state (`dt` is
        not used: the gain is that of the continuous design model)."""
        return self.gain()

    def step(self, state, meas, dt):
        tau = -(state @ design_state(self.design, meas))
        return self.design.allocate(tau), state


DEFAULT_OMEGA = (2 * np.pi * 2.5, 2 * np.pi * 3.0, 2 * np.pi * 3.0)
"""Default closed-loop natural frequencies of `PolePlacement.from_params`, heave, pitch, roll
(rad/s): 2.5, 3, 3 Hz. With `DEFAULT_ZETA` this keeps the stroke inside the ±75 mm AVI travel on
the 0.1 m Watt hump at 20 km/h (about 71 mm, nominal and Table 5 load) at roughly half the
non-isolated a_w; softer axes isolate better but need more stroke than the AVI has."""
DEFAULT_ZETA = (1.0, 0.5, 0.5)
"""Default closed-loop damping ratios of `PolePlacement.from_params`, heave, pitch, roll."""


class PolePlacement(_StateFeedback):
    """Pole placement on the compartment design model, per axis.

    Each axis (heave, pitch, roll) gets the closed-loop characteristic polynomial
    ``s² + 2ζω s + ω²``. The design model is fully actuated (3 inputs for 3 degrees of freedom,
    ``M`` invertible), so with ``B = [0; M⁻¹]`` the gain

        K = M [diag(ω²), diag(2ζω)] − [K_a, C_a]

    (``K_a``, ``C_a`` the design model's stiffness and damping at the rectangle centre) gives the
    closed loop ``A − B K = [[0, I], [−diag(ω²), −diag(2ζω)]]``: decoupled axes whose poles
    are ``−ζω ± ω√(ζ² − 1)``. Physically, each axis then rides on the body through a spring of
    ``ω²`` per unit mass with a *skyhook* damper of ``2ζω`` on the absolute velocity (plus the
    air spring's own damping of the body velocity, ``E v_b``).

    **Arguments:**

    - `design`: the `DesignModel` (geometry and nominal ``M``, ``K_a``, ``C_a``).
    - `omega`: natural frequency per axis (rad/s), > 0; shape (3,) or a scalar for all axes.
    - `zeta`: damping ratio per axis, > 0; shape (3,) or a scalar.
    """

    design: DesignModel
    omega: jax.Array
    """(3,) closed-loop natural frequency per axis, heave, pitch, roll (rad/s)."""
    zeta: jax.Array
    """(3,) closed-loop damping ratio per axis."""

    def __init__(self, design: DesignModel, omega, zeta):
        _check_design("PolePlacement", design)
        omega = _axis_vector("PolePlacement", "omega", omega)
        zeta = _axis_vector("PolePlacement", "zeta", zeta)
        for name, v, unit in (("omega", omega, " rad/s"), ("zeta", zeta, "")):
            _check_finite("PolePlacement", name, v)
            if not is_traced(v) and np.any(np.asarray(v) <= 0):
                raise ValueError(
                    f"PolePlacement {name} = {np.asarray(v).tolist()}{unit} must be > 0 on every "
                    f"axis ({_AXES}) for a stable closed loop."
                )
        self.design = design
        self.omega = omega
        self.zeta = zeta

    @classmethod
    def from_params(cls, params: P.Params, omega=DEFAULT_OMEGA, zeta=DEFAULT_ZETA):
        """Pole placement on the nominal design model of `params` (`design_model`).

        **Arguments:** `params` (`ambujax.Params`), `omega` (rad/s) and `zeta` as in the class;
        defaults `DEFAULT_OMEGA` and `DEFAULT_ZETA` (2.5, 3, 3 Hz; ζ = 1, 0.5, 0.5).

        **Returns:** a `PolePlacement`.
        """
        return cls(design_model(params), omega, zeta)

    @classmethod
    def from_poles(cls, design: DesignModel, poles):
        """Pole placement from explicit poles, two per axis.

        **Arguments:**

        - `design`: the `DesignModel`.
        - `poles`: (3, 2) poles (rad/s, complex), row i for axis i (heave, pitch, roll); each row
          a complex-conjugate pair or two real poles, all in the open left half-plane.

        **Returns:** the `PolePlacement` with ``ω = √(s₁s₂)``, ``ζ = −(s₁ + s₂)/(2ω)`` per axis.
        """
        poles = jnp.asarray(poles, dtype=complex)
        if poles.shape != (3, 2):
            raise ValueError(
                f"PolePlacement poles have shape {poles.shape}; give two poles per axis "
                f"({_AXES}), shape (3, 2)."
            )
        if not is_traced(poles):
            pn = np.asarray(poles)
            _check_finite("PolePlacement", "poles", pn)
            scale = np.maximum(np.abs(pn).max(axis=1), np.finfo(float).tiny)
            pair = np.abs(pn[:, 0] - np.conj(pn[:, 1])) <= 1e-9 * scale
            real = np.all(np.abs(pn.imag) <= 1e-9 * scale[:, None], axis=1)
            if not np.all(pair | real):
                raise ValueError(
                    f"PolePlacement poles = {pn.tolist()}: each axis needs a complex-conjugate "
                    "pair or two real poles (a real closed loop)."
                )
            if np.any(pn.real >= 0):
                raise ValueError(
                    f"PolePlacement poles = {pn.tolist()} must all have negative real parts."
                )
        prod = jnp.real(poles[:, 0] * poles[:, 1])
        total = jnp.real(poles[:, 0] + poles[:, 1])
        omega = jnp.sqrt(prod)
        return cls(design, omega, -total / (2 * omega))

    def gain(self):
        return _axis_gain(self.design, self.omega, self.zeta)


DEFAULT_STROKE_SCALE = 0.01
"""Default stroke scale of `LQR.from_params` (m, per AVI unit; Bryson's rule)."""
DEFAULT_VELOCITY_SCALE = 0.2
"""Default absolute-velocity scale of `LQR.from_params` (m/s, per mount)."""
DEFAULT_FORCE_SCALE = 1000.0
"""Default motor-force scale of `LQR.from_params` (N, per motor). With the other defaults (and
no acceleration weight) the stroke stays inside the ±75 mm AVI travel on the 0.1 m Watt hump at
20 km/h (about 65 mm) at roughly 0.65 x the non-isolated a_w."""


class LQR(_StateFeedback):
    """Linear-quadratic regulator on the compartment design model.

    The gain ``K`` minimizes, for the design model ``ẋ = A x + B τ`` (``v_b = 0``),

        J = ∫ pᵀ Q_p p + vᵀ Q_v v + aᵀ Q_a a + τᵀ R τ dt,

    with ``p`` the relative displacement (stroke), ``v`` the absolute velocity, ``a = v̇ =
    M⁻¹(−K_a p − C_a v + τ)`` the absolute acceleration of the compartment (comfort) and ``τ``
    the virtual inputs (force). The acceleration term couples state and input; it becomes the
    cross weight ``S`` of `ambujax._linalg.lqr_gain`: ``Q = diag(Q_p, Q_v) + A₂ᵀQ_aA₂``,
    ``S = A₂ᵀQ_aB₂``, ``R = R_τ + B₂ᵀQ_aB₂`` with ``[A₂, B₂]`` the acceleration rows of
    ``[A, B]``. Then ``K = R⁻¹(BᵀX + Sᵀ)`` with ``X`` the stabilizing Riccati solution.

    Weights are per axis (heave, pitch, roll), each a (3,) diagonal or a symmetric (3, 3)
    matrix; units follow the axes: heave 1/m², pitch and roll 1/rad² for `q_stroke`; s²/m²,
    s²/rad² for `q_velocity`; s⁴/m², s⁴/rad² for `q_acceleration`; 1/N², 1/(N m)² for
    `r_force`. `from_params` builds them from per-mount scales (Bryson's rule).

    The gain is computed by `gain` (in `init`, once per simulation), a differentiable function of
    the weights and of the design model (implicit differentiation of the Riccati equation).
    Newton–Kleinman starts from a pole-placement gain (1 Hz, critical damping), which stabilizes
    the design model whatever its values.

    **Arguments:**

    - `design`: the `DesignModel`.
    - `q_stroke`: weight on ``p`` (≥ 0).
    - `q_velocity`: weight on ``v`` (≥ 0).
    - `r_force`: weight on ``τ`` (> 0, positive definite).
    - `q_acceleration`: weight on ``a`` (≥ 0); default 0.
    - `iterations`: Newton–Kleinman iterations (static), default 40.
    """

    design: DesignModel
    q_stroke: jax.Array
    """(3,) or (3, 3) weight on the relative displacement ``p``."""
    q_velocity: jax.Array
    """(3,) or (3, 3) weight on the absolute velocity ``v``."""
    r_force: jax.Array
    """(3,) or (3, 3) weight on the virtual inputs ``τ``."""
    q_acceleration: jax.Array
    """(3,) or (3, 3) weight on the absolute acceleration ``v̇``."""
    iterations: int = eqx.field(static=True)

    def __init__(self, design: DesignModel, q_stroke, q_velocity, r_force, q_acceleration=0.0,
                 *, iterations: int = 40):
        _check_design("LQR", design)
        self.design = design
        self.q_stroke = _weight("LQR", "q_stroke", q_stroke, definite=False)
        self.q_velocity = _weight("LQR", "q_velocity", q_velocity, definite=False)
        self.r_force = _weight("LQR", "r_force", r_force, definite=True)
        self.q_acceleration = _weight("LQR", "q_acceleration", q_acceleration, definite=False)
        self.iterations = integer("LQR iterations", iterations)  # static: a whole number
        if self.iterations < 1:
            raise ValueError(f"LQR iterations = {iterations} must be >= 1.")

    @classmethod
    def from_scales(cls, design: DesignModel, stroke_scale=DEFAULT_STROKE_SCALE,
                    velocity_scale=DEFAULT_VELOCITY_SCALE, force_scale=DEFAULT_FORCE_SCALE,
                    acceleration_scale=None, *, iterations: int = 40):
        """Weights by Bryson's rule on the four AVI units.

        The cost is ``Σᵢ (sᵢ/s̄)² + (vᵢ/v̄)² + (aᵢ/ā)² + (uᵢ/ū)²`` over the mounts i: stroke
        ``sᵢ`` (m), absolute velocity ``vᵢ`` (m/s) and acceleration ``aᵢ`` (m/s²) of the
        compartment at the mount, motor force ``uᵢ`` (N). With ``s = S p`` and ``u = alloc τ``
        this is ``Q_p = SᵀS/s̄²``, ``Q_v = SᵀS/v̄²``, ``Q_a = SᵀS/ā²``, ``R = allocᵀalloc/ū²``.

        **Arguments:** `design`; `stroke_scale` s̄ (m), `velocity_scale` v̄ (m/s), `force_scale`
        ū (N), each > 0 (differentiable); `acceleration_scale` ā (m/s²) or None for no
        acceleration weight; `iterations`.

        **Returns:** an `LQR`.
        """
        _check_design("LQR", design)
        scales = {"stroke_scale": stroke_scale, "velocity_scale": velocity_scale,
                  "force_scale": force_scale}
        if acceleration_scale is not None:
            scales["acceleration_scale"] = acceleration_scale
        vals = {}
        for name, v in scales.items():
            v = jnp.asarray(v, dtype=float)
            if v.ndim != 0:
                raise ValueError(f"LQR {name} has shape {v.shape}; give a scalar.")
            if not is_traced(v) and not (np.isfinite(float(v)) and float(v) > 0):
                raise ValueError(f"LQR {name} = {float(v)} must be a positive finite number.")
            vals[name] = v
        sts = design.s.T @ design.s
        ata = design.alloc.T @ design.alloc
        q_a = (sts / vals["acceleration_scale"] ** 2 if acceleration_scale is not None
               else jnp.zeros((3, 3)))
        return cls(design, sts / vals["stroke_scale"] ** 2, sts / vals["velocity_scale"] ** 2,
                   ata / vals["force_scale"] ** 2, q_a, iterations=iterations)

    @classmethod
    def from_params(cls, params: P.Params, stroke_scale=DEFAULT_STROKE_SCALE,
                    velocity_scale=DEFAULT_VELOCITY_SCALE, force_scale=DEFAULT_FORCE_SCALE,
                    acceleration_scale=None, *, iterations: int = 40):
        """`from_scales` on the nominal design model of `params` (`design_model`). Defaults:
        `DEFAULT_STROKE_SCALE`, `DEFAULT_VELOCITY_SCALE`, `DEFAULT_FORCE_SCALE`."""
        return cls.from_scales(design_model(params), stroke_scale, velocity_scale, force_scale,
                               acceleration_scale, iterations=iterations)

    def weights(self):
        """The LQR problem ``(A, B, Q, R, S)`` of the design model (see the class docstring)."""
        a, b, _ = self.design.state_space()
        a2, b2 = a[3:], b[3:]
        w_a = _as_matrix(self.q_acceleration)
        z3 = jnp.zeros((3, 3), a.dtype)
        q = jnp.block([[_as_matrix(self.q_stroke), z3], [z3, _as_matrix(self.q_velocity)]])
        q = q + a2.T @ w_a @ a2
        s = a2.T @ w_a @ b2
        r = _as_matrix(self.r_force) + b2.T @ w_a @ b2
        return a, b, q, r, s

    def _solve(self):
        a, b, q, r, s = self.weights()
        k0 = _axis_gain(self.design, jnp.full(3, 2 * np.pi, a.dtype), jnp.ones(3, a.dtype))
        return lqr_gain(a, b, q, r, s, k0=k0, iterations=self.iterations)

    def riccati(self):
        """The stabilizing Riccati solution ``X`` (6, 6); ``J = x₀ᵀ X x₀``."""
        return self._solve()[1]

    def gain(self):
        return self._solve()[0]


# ----------------------------------------------------------------------------------------------
# Registration

_TWO_PI = 2 * np.pi

POLE_SPEC = register(ControllerSpec(
    name="pole", cls=PolePlacement,
    build=lambda params, omega, zeta: PolePlacement.from_params(params, omega, zeta),
    tunables=(Tunable("omega", DEFAULT_OMEGA, _TWO_PI * 0.2, _TWO_PI * 10.0, "log", "rad/s",
                      "closed-loop natural frequency per axis", POSITIVE),
              Tunable("zeta", DEFAULT_ZETA, 0.1, 3.0, "log", "-",
                      "closed-loop damping ratio per axis", POSITIVE)),
    summary="pole placement per axis (heave, pitch, roll) on the compartment design model"))

LQR_SPEC = register(ControllerSpec(
    name="lqr", cls=LQR,
    build=lambda params, stroke_scale, velocity_scale, force_scale: LQR.from_params(
        params, stroke_scale, velocity_scale, force_scale),
    tunables=(Tunable("stroke_scale", DEFAULT_STROKE_SCALE, 1e-3, 0.5, "log", "m",
                      "LQR stroke scale (Bryson's rule)", POSITIVE),
              Tunable("velocity_scale", DEFAULT_VELOCITY_SCALE, 1e-3, 10.0, "log", "m/s",
                      "LQR absolute-velocity scale (Bryson's rule)", POSITIVE),
              Tunable("force_scale", DEFAULT_FORCE_SCALE, 10.0, 1e5, "log", "N",
                      "LQR motor-force scale (Bryson's rule)", POSITIVE)),
    summary="linear-quadratic regulator on the compartment design model"))
