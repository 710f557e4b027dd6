"""Model-reference adaptive control (MRAC) of the compartment's heave, pitch and roll.

The paper's §5, made well-posed in the Lavretsky–Wise form. The controller works on the
compartment design model (`ambujax.controllers.design_model`): state ``x = [p, v]`` — the
compartment's heave, pitch and roll relative to the body at the AVI rectangle centre (from the
stroke encoders) and its absolute rates (from the compartment IMU) — and three virtual inputs
``τ`` (heave force, pitch and roll moments) allocated to the four motors by the fixed geometric
matrix.

**Plant, as the adaptive law sees it.** ``ẋ = A x + E v_b + B Λ (τ + Θᵀ Φ)`` with ``B = [0; I]``
known, ``Λ = M⁻¹`` (the compartment's mass matrix at the rectangle centre) *unknown* and
symmetric positive definite, ``A`` unknown (the air springs ``K`` and dampers ``C`` follow the
load through level control), ``v_b`` the body's measured velocity at the centre (the kinematic
term ``E v_b = [−v_b; 0]``) and ``Φ = [1]`` a constant regressor for a constant load (the
weight of someone who joins during the ride). The body's motion at the mounts enters through the
air springs in the input channel (a matched disturbance): it is the measured signal ``r``.

**Reference model** per axis: an ideal compartment that rides on the body through a soft spring
with skyhook damping, ``q̈_r = −2 ζ_r λ q̇_r − λ² (q_r − q_b) + K_ff r`` (the paper's
``Kp = λ²``, ``Kd = 2λ`` for ζ_r = 1), i.e. ``ẋ_r = A_r x_r + E v_b + B K_ff r`` with
``r = [v_b, a_b]`` the body's velocity and acceleration at the centre (measured), and a tunable
feedforward ``K_ff`` (3 x 6; zero by default) for the design optimizer.

**Front-to-rear preview bank (optional).** The rear of the body meets every road feature one
wheelbase later than the front. With ``n_preview = N > 0`` the controller keeps a causal memory
of the body's motion at the *front* mounts: the heave-like ``(v_FL + v_FR)/2`` and roll-like
``(v_FL − v_FR)/2`` body velocities each drive a chain of N identical first-order lags
``ℓ̇_1 = a (s − ℓ_1)``, ``ℓ̇_k = a (ℓ_{k−1} − ℓ_k)`` (a gamma-kernel basis whose k-th impulse
response peaks at ``(k − 1)/a`` seconds), discretized exactly. The 2N lag outputs (m/s) extend
``r`` and ``K_ff`` gets 2N more columns, so a tuned feedforward can start moving the compartment's
rear before the body's rear rises. Only measured signals are used; the controller has no road
preview and no knowledge of the speed.

**Control and laws.** ``τ = K̂_xᵀ x + K̂_rᵀ r − Θ̂ᵀ Φ`` with ``e = x − x_r``, ``A_rᵀ P + P A_r =
−Q`` and

    dK̂_x/dt = −Γ_x x eᵀ P B,   dK̂_r/dt = −Γ_r r eᵀ P B,   dΘ̂/dt = Γ_Θ Φ eᵀ P B,

which make ``V = eᵀPe + tr(K̃_xᵀ Γ_x⁻¹ K̃_x Λ) + tr(K̃_rᵀ Γ_r⁻¹ K̃_r Λ) + tr(Θ̃ᵀ Γ_Θ⁻¹ Θ̃ Λ)``
non-increasing. The estimates start at the ideal gains of the *nominal* design model (so with the
nominal load MRAC starts matched) and are updated once per sample (forward Euler at the
controller rate); the reference model is discretized exactly (zero-order hold of its inputs).

**Robustness.** A box projection keeps every estimate within ``bound_*`` of its initial value
(applied after each update: the sampled-data form of the projection operator for a box); an
optional e-modification (leakage ``σ ‖Bᵀ P e‖`` towards the initial estimates) and an optional
dead zone (no adaptation while ``eᵀPe`` is below ``dead_zone²``, smoothly).

**No wind-up.** When a commanded motor force approaches the peak force, adaptation is frozen
smoothly: every rate is multiplied by ``Π_i s(|u_i| / F_peak)`` where ``s`` falls from 1 at 85 %
of the peak to 0 at 100 % (a cubic smoothstep). The adaptive law is only valid while the plant
receives the commanded input; freezing it while a motor saturates stops the estimates from
drifting to compensate a deficit they cannot remove.

**Differentiation.** The three estimates are stacked in one matrix and updated (laws and
projection together) by `_adapt`; the freeze, dead-zone and leakage chain is `_rate`. Both have
hand-written reverse-mode rules: reverse mode (`jax.grad`, `jax.vjp`, also twice) works and is
cheap; forward mode (`jax.jvp`, `jax.jacfwd`) through the MRAC does not (JAX refuses it for a
function with a custom VJP).
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import params as P
from .._checks import FINITE, NONNEGATIVE, POSITIVE, check_range, integer, is_traced
from .. import _linalg
from .._linalg import lyapunov_p as _lyapunov_p
from .._lti import c2d
from .._ops import split
from .. import sensors as _sensors
from .base import Controller, FrontEnd
from .design_model import DesignModel, design_model
from .registry import ControllerSpec, Tunable, register


def _f(x):
    return jnp.asarray(x, dtype=float)


def _numbers(name, value):
    """Refuse a setting that is not a number or an array of numbers (a string, say), naming it;
    its range is checked when the MRAC is built (`SETTING_RULES`)."""
    if value is None or is_traced(value):
        return
    try:
        _f(value)
    except (TypeError, ValueError):
        raise ValueError(f"MRAC.{name} = {value!r} must be a number or an array of "
                         "numbers.") from None


class MRACState(eqx.Module):
    """Internal state of `MRAC` (recorded at every sample in the trajectory).

    The three estimates are kept stacked in one matrix, ``gains = [K̂_x; K̂_r; −Θ̂]`` (so that
    ``τ = gainsᵀ [x; r; Φ]`` and one update serves all three); `k_x`, `k_r` and `theta` read
    them back (for one state or a recorded series alike).
    """

    x_ref: jax.Array
    """(6,) reference-model state ``[p_r, v_r]``."""
    gains: jax.Array
    """(7 + n_r, 3) stacked estimates ``[K̂_x; K̂_r; −Θ̂]``."""
    error: jax.Array
    """(6,) tracking error ``e = x − x_r`` at this sample."""
    x: jax.Array
    """(6,) measured design-model state at this sample."""
    freeze: jax.Array
    """Adaptation factor of this sample (1 = adapting, 0 = frozen by saturation)."""
    lag: jax.Array
    """(2 n_preview,) states of the front-to-rear preview bank (m/s); empty without one."""
    discrete: tuple | None
    """Constants: the exact discretization of the reference model, the initial estimates, P and
    the projection box (not recorded in trajectories: `MRAC.record` drops them)."""

    @property
    def k_x(self):
        """(6, 3) estimate K̂_x."""
        return self.gains[..., :6, :]

    @property
    def k_r(self):
        """(n_r, 3) estimate K̂_r."""
        return self.gains[..., 6:-1, :]

    @property
    def theta(self):
        """(1, 3) estimate Θ̂."""
        return -self.gains[..., -1:, :]


@jax.custom_vjp
def _adapt(gains, phi, epb, rate, leak, gam, k0, half):
    """One projected update of the stacked estimates (the adaptive laws of the module
    docstring, forward Euler, then the box projection):
    ``clip(G − rate Γ (φ ēᵀ + leak (G − G₀)), G₀ − half, G₀ + half)``.

    `gains`, `k0` (G₀), `half`: (m, 3); `phi`: (m,) regressor ``[x; r; Φ]``; `epb`: (3,)
    ``(Bᵀ P e)``; `rate`, `leak`: scalars; `gam`: (m, 1) adaptation rates. Its reverse-mode
    rule is written out (`_adapt_bwd`): the projected update is most of the controller's
    operations, and the generic rule stores a dozen intermediates per sample; this one stores
    the inputs and recomputes one product. The box is given by its centre and half-widths (not
    its two corners) so that the backward pass accumulates two (m, 3) gradients of loop
    constants per sample instead of three.
    """
    return _adapt_fwd(gains, phi, epb, rate, leak, gam, k0, half)[0]


def _adapt_pre(gains, phi, epb, rate, leak, gam, k0):
    drift = phi[:, None] * epb[None, :] + leak * (gains - k0)
    return gains - rate * gam * drift, drift


def _adapt_fwd(gains, phi, epb, rate, leak, gam, k0, half):
    pre, _ = _adapt_pre(gains, phi, epb, rate, leak, gam, k0)
    return jnp.clip(pre, k0 - half, k0 + half), (gains, phi, epb, rate, leak, gam, k0, half)


def _adapt_bwd(res, g):
    gains, phi, epb, rate, leak, gam, k0, half = res
    pre, drift = _adapt_pre(gains, phi, epb, rate, leak, gam, k0)
    zero = jnp.zeros_like(g)
    # jnp.clip = min(max(pre, lo), hi): the cotangent goes to whichever argument is selected;
    # lo = G₀ − half, hi = G₀ + half.
    at_hi = pre > k0 + half
    at_lo = (pre < k0 - half) & ~at_hi
    g_pre = jnp.where(at_hi | at_lo, zero, g)
    g_half = jnp.where(at_hi, g, jnp.where(at_lo, -g, zero))
    g_drift = -rate * gam * g_pre
    g_gains = g_pre + leak * g_drift
    return (g_gains, g_drift @ epb, phi @ g_drift, -jnp.sum(g_pre * gam * drift),
            jnp.sum(g_drift * (gains - k0)),
            -rate * jnp.sum(g_pre * drift, axis=1, keepdims=True),
            (g - g_pre) - leak * g_drift, g_half)


_adapt.defvjp(_adapt_fwd, _adapt_bwd)


_QUADRATIC = np.asarray([[1.0] * 6 + [0.0] * 3, [0.0] * 6 + [1.0] * 3])
"""Which terms of ``[e; Bᵀ P e] ⊙ [P e; Bᵀ P e]`` make ``eᵀ P e`` and ``‖Bᵀ P e‖²`` (`_rate`)."""


def _rate_parts(u, err, pe, peak, dz, sigma, dt):
    """`_rate` and the partial derivatives its reverse-mode rule needs."""
    # Reciprocals of loop constants (hoisted out of the loop by XLA): a product fuses with its
    # neighbours where a division, an expensive operation, stays an operation of its own.
    inv_peak = 1.0 / peak
    ratio = jnp.abs(u) * inv_peak
    s = jnp.clip((ratio - 0.85) * (1.0 / 0.15), 0.0, 1.0)
    f = 1.0 - s * s * (3.0 - 2.0 * s)
    # Products of the other three factors (no division: a factor may be 0), written out: four
    # elements' products as element-wise operations fuse into their consumers, where a
    # reduction is a kernel of its own.
    f0, f1, f2, f3 = f[0], f[1], f[2], f[3]
    f01, f23 = f0 * f1, f2 * f3
    others = jnp.stack([f1 * f23, f0 * f23, f01 * f3, f01 * f2])
    freeze = f01 * f23
    df = others * (-6.0 / 0.15) * s * (1.0 - s)  # ∂freeze/∂ratio_i (0 where s is 0 or 1)
    d_u = df * jnp.sign(u) * inv_peak
    d_peak = -jnp.sum(df * ratio) * inv_peak
    epb = pe[3:]  # eᵀ P B with B = [0; I]
    # Both quadratic forms in one reduction (each reduction is a kernel of its own).
    quad = jnp.sum(jnp.asarray(_QUADRATIC, pe.dtype) * (jnp.concatenate([err, epb])
                                                       * jnp.concatenate([pe, epb]))[None, :],
                   axis=1)
    vpe, sq = quad[0], quad[1]
    has = dz > 0
    inv_dz = 1.0 / jnp.where(has, dz, 1.0)
    q = (vpe - dz) * inv_dz
    zone = jnp.where(has, jnp.clip(q, 0.0, 1.0), 1.0)
    ramp = has & (q > 0.0) & (q < 1.0)
    d_zone_vpe = jnp.where(ramp, inv_dz, 0.0)
    d_zone_dz = jnp.where(ramp, -vpe * inv_dz * inv_dz, 0.0)
    rate = dt * freeze * zone
    pos = sq > 0
    norm = jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)
    unit = epb * jnp.where(pos, 1.0 / jnp.where(pos, norm, 1.0), 0.0)  # ∂‖Bᵀ P e‖/∂(Bᵀ P e)
    leak = sigma * norm
    res = (err, pe, d_u, d_peak, freeze, zone, d_zone_vpe, d_zone_dz, norm, unit, sigma)
    return (freeze, epb, rate, leak), res


@functools.partial(jax.custom_vjp, nondiff_argnums=(6,))
def _rate(u, err, pe, peak, dz, sigma, dt):
    """Freeze factor, ``Bᵀ P e``, adaptation step and leakage of one sample.

    `u` (4,) commanded motor forces (N), `err` (6,) tracking error e, `pe` (6,) its product
    ``P e`` (from the front end: `AdaptiveLaw.front_end`), `peak` the designer's peak force (N),
    `dz` the squared dead zone, `sigma` the e-modification gain, `dt` the sample interval (s,
    static). The freeze factor is ``Π_i s(|u_i| / peak)`` (module docstring), the step ``dt ·
    freeze · zone`` with the dead zone's smooth ramp on ``eᵀ P e``, the leakage ``σ ‖Bᵀ P e‖``.
    Its reverse-mode rule (`_rate_bwd`) is written out: the forward pass keeps the few partial
    derivatives it computes anyway, and the backward pass is a handful of products instead of a
    rematerialized chain of scalar functions.
    """
    return _rate_parts(u, err, pe, peak, dz, sigma, dt)[0]


def _rate_bwd(dt, res, g):
    err, pe, d_u, d_peak, freeze, zone, d_zone_vpe, d_zone_dz, norm, unit, sigma = res
    g_freeze, g_epb, g_rate, g_leak = g
    g_freeze = g_freeze + g_rate * dt * zone
    g_zone = g_rate * dt * freeze
    g_vpe = g_zone * d_zone_vpe
    g_pe = (jnp.concatenate([jnp.zeros(3, pe.dtype), g_epb + g_leak * sigma * unit])
            + g_vpe * err)
    return (g_freeze * d_u, g_vpe * pe, g_pe, g_freeze * d_peak, g_zone * d_zone_dz,
            g_leak * norm)


_rate.defvjp(_rate_parts, _rate_bwd)


DEFAULT_LAM = 2 * math.pi * 0.5
"""Default reference-model natural frequency of every axis (rad/s): 0.5 Hz, the paper's."""
DEFAULT_ZETA = 1.0
"""Default reference-model damping ratio of every axis (-): critical, the paper's Kd = 2λ."""
DEFAULT_GAMMA = 3e6
"""Default adaptation rate of all three laws (-): the rate of the paper's design as reproduced
(`ambujax.analysis.reproduce`) and the start of the design optimizer."""
DEFAULT_PREVIEW_POLE = 2 * math.pi * 2.0
"""Default pole of the preview bank's lags (rad/s)."""

SETTING_RULES = {
    "lam": (POSITIVE, "rad/s"), "zeta": (POSITIVE, "-"), "k_ff": (FINITE, "1/s | -"),
    "q": (POSITIVE, "-"), "gamma_x": (NONNEGATIVE, "-"), "gamma_r": (NONNEGATIVE, "-"),
    "gamma_theta": (NONNEGATIVE, "-"), "bound_x": (NONNEGATIVE, "-"),
    "bound_r": (NONNEGATIVE, "-"), "bound_theta": (NONNEGATIVE, "N | N m"),
    "sigma": (NONNEGATIVE, "-"), "dead_zone": (NONNEGATIVE, "-"),
    "preview_pole": (POSITIVE, "rad/s"),
}
"""The allowed range and unit of each MRAC setting (an adaptation rate of 0 switches that law
off); checked on concrete values when an MRAC is built, and by `ambujax.design` at the bounds of
its design variables."""


class AdaptiveLaw(Controller):
    """The adaptive laws shared by the MRAC and the baseline + MRAC augmentation
    (`ambujax.controllers.augmented`), on the compartment design model.

    A subclass says what its reference model is (`reference_accel`: the acceleration row of
    ``ẋ_r``) and what fixed baseline acts beside the adaptive part (`baseline_gains` as the design
    model sees it, `baseline_readout` as the motors receive it; none for the plain MRAC). From
    those the matching gains, the Lyapunov matrix, the projection box and the one-sample update
    are the same: ``τ_ad = K̂ᵀ φ`` with ``φ = [x; r; 1]``, ``u = u_bl + allocate(τ_ad)``
    and the laws of the module docstring.
    """

    design: DesignModel
    q: jax.Array = eqx.field(converter=_f)
    """(6,) diagonal of Q in ``A_rᵀP + PA_r = −Q``."""
    gamma_x: jax.Array = eqx.field(converter=_f)
    """Adaptation rate of K̂_x: scalar or (6,) diagonal of Γ_x."""
    gamma_r: jax.Array = eqx.field(converter=_f)
    """Adaptation rate of K̂_r: scalar or (n_r,) diagonal of Γ_r."""
    gamma_theta: jax.Array = eqx.field(converter=_f)
    """Adaptation rate of Θ̂: scalar."""
    bound_x: jax.Array = eqx.field(converter=_f)
    """Projection half-width for each entry of K̂_x about its initial value (same units)."""
    bound_r: jax.Array = eqx.field(converter=_f)
    bound_theta: jax.Array = eqx.field(converter=_f)
    sigma: jax.Array = eqx.field(converter=_f)
    """e-modification gain (0: off)."""
    dead_zone: jax.Array = eqx.field(converter=_f)
    """Dead zone on ``sqrt(eᵀPe)`` (0: off)."""

    @property
    @abc.abstractmethod
    def n_r(self) -> int:
        """Length of the measured signal ``r``."""

    @abc.abstractmethod
    def reference_accel(self):
        """``(A_21, A_22, B_r)`` of the reference model's acceleration,
        ``v̇_r = A_21 p_r + A_22 v_r + B_r r``: (3, 3), (3, 3), (3, n_r)."""

    def baseline_gains(self):
        """``(K_bx, K_br)``, (6, 3) and (n_r, 3): the fixed baseline as the design model sees
        it, ``τ_bl = K_bxᵀ x + K_brᵀ r`` (zero: the plain MRAC has no baseline)."""
        dtype = self.q.dtype
        return jnp.zeros((6, 3), dtype), jnp.zeros((self.n_r, 3), dtype)

    def baseline_readout(self):
        """The baseline's (4, 24) map from the mount readings to the motor forces
        (`ambujax.sensors.readout`), or None (no baseline)."""
        return None

    def initial_gains(self):
        """The estimates' starting values ``(K̂_x, K̂_r, Θ̂)``: the matching gains of the nominal
        design model (so that with the nominal load the controller starts matched)."""
        return self.ideal_gains(self.design)

    def _lags(self, dt):
        """Discretized preview bank ``(Φ_l, Γ_l)`` (none here: empty matrices)."""
        dtype = self.q.dtype
        return jnp.zeros((0, 0), dtype), jnp.zeros((0, 2), dtype)


    # -- the reference model and the ideal (matching) gains ------------------------------

    def reference_matrices(self):
        """``(A_r, E, B_m)`` of ``ẋ_r = A_r x_r + E v_b + B_m r`` (6, 6), (6, 3), (6, n_r)."""
        a21, a22, b_r = self.reference_accel()
        dtype = a21.dtype
        z3 = jnp.zeros((3, 3), dtype)
        i3 = jnp.eye(3, dtype=dtype)
        a_r = jnp.block([[z3, i3], [a21, a22]])
        e = jnp.concatenate([-i3, z3])
        b_m = jnp.concatenate([jnp.zeros((3, self.n_r), dtype), b_r])
        return a_r, e, b_m

    def ideal_gains(self, design: DesignModel):
        """Matching gains ``(K_x*, K_r*, Θ*)`` for the compartment `design` (its M, K, C):
        the adaptive gains with which the plant, baseline included, behaves exactly as the
        reference model."""
        m, k, c = design.mass, design.stiffness, design.damping
        a21, a22, b_r = self.reference_accel()
        k_bx, k_br = self.baseline_gains()
        kx_t = jnp.concatenate([k + m @ a21, c + m @ a22], axis=1) - k_bx.T
        kr_t = (m @ b_r - jnp.concatenate([c, jnp.zeros((3, self.n_r - 3), c.dtype)], axis=1)
                - k_br.T)
        theta = jnp.zeros((1, 3), m.dtype)
        return kx_t.T, kr_t.T, theta

    def lyapunov_p(self):
        """P of ``A_rᵀ P + P A_r = −Q``."""
        a_r, _, _ = self.reference_matrices()
        return _lyapunov_p(a_r, jnp.diag(self.q))

    # -- the controller interface ---------------------------------------------------------

    def init(self, dt):
        a_r, e, b_m = self.reference_matrices()
        phi, g_in, _, _ = c2d(a_r, jnp.concatenate([e, b_m], axis=1),
                              jnp.zeros((6, 0), a_r.dtype), dt)
        kx, kr, theta = self.initial_gains()
        z6 = jnp.zeros(6, kx.dtype)
        phi_l, g_l = self._lags(dt)
        gains0 = jnp.concatenate([kx, kr, -theta])
        half = jnp.concatenate([jnp.broadcast_to(self.bound_x, kx.shape),
                                jnp.broadcast_to(self.bound_r, kr.shape),
                                jnp.broadcast_to(self.bound_theta, theta.shape)])
        gam = jnp.concatenate([jnp.broadcast_to(self.gamma_x, (6,)),
                               jnp.broadcast_to(self.gamma_r, (self.n_r,)),
                               jnp.broadcast_to(self.gamma_theta, (1,))])[:, None]
        # One matrix for the reference model's update from [x_r, v_b, r] (6 + 3 + n_r).
        ref = jnp.concatenate([phi, g_in], axis=1)
        return MRACState(x_ref=z6, gains=gains0, error=z6, x=z6,
                         freeze=jnp.ones((), kx.dtype), lag=jnp.zeros(phi_l.shape[0], kx.dtype),
                         discrete=(ref, gains0, half, gam,
                                   self.lyapunov_p(), phi_l, g_l))

    def record(self, state: MRACState):
        return MRACState(x_ref=state.x_ref, gains=state.gains, error=state.error, x=state.x,
                         freeze=state.freeze, lag=state.lag, discrete=None)

    def front_end(self, state: MRACState) -> FrontEnd:
        """The law's linear part (`ambujax.controllers.FrontEnd`).

        Features ``f = [x, v_b, a_b, front, u_bl]``: the design-model state ``x = [p, v]`` and
        the body's velocity and acceleration at the rectangle centre (the four corner readings
        to heave, pitch and roll), with a preview bank the heave- and roll-like front body
        velocities, with a baseline its motor forces. Linear state ``s = [x_r, ℓ]``: the
        reference model and the preview bank, both discretized exactly (`init`). Outputs
        ``o = [φ, e, P e, u_bl]``: the regressor ``φ = [x; r; 1]`` with ``r = [v_b, a_b, ℓ]``,
        the tracking error ``e = x − x_r``, its product with the Lyapunov matrix and the
        baseline's forces."""
        ref, _, _, _, p_mat, phi_l, g_l = state.discrete
        dtype = ref.dtype
        sp = self.design.s_pinv
        n_l = phi_l.shape[0]
        n_r = self.n_r
        rows = [_sensors.readout(3, dtype, stroke=sp), _sensors.readout(3, dtype, comp_velocity=sp),
                _sensors.readout(3, dtype, body_velocity=sp),
                _sensors.readout(3, dtype, body_acceleration=sp)]
        if n_l:  # the heave- and roll-like front body velocities
            front = jnp.asarray([[0.5, 0.5, 0.0, 0.0], [0.5, -0.5, 0.0, 0.0]], dtype)
            rows.append(_sensors.readout(2, dtype, body_velocity=front))
        bl = self.baseline_readout()
        if bl is not None:
            rows.append(jnp.asarray(bl, dtype))
        readout = jnp.concatenate(rows)
        n_f, n_s = readout.shape[0], 6 + n_l
        # The reference model's update from [x_r, v_b, r], r = [v_b, a_b, ℓ].
        a = jnp.zeros((n_s, n_s), dtype).at[:6, :6].set(ref[:, :6])
        a = a.at[:6, 6:].set(ref[:, 15:15 + n_l]).at[6:, 6:].set(phi_l)
        b = jnp.zeros((n_s, n_f), dtype).at[:6, 6:9].set(ref[:, 6:9] + ref[:, 9:12])
        b = b.at[:6, 9:12].set(ref[:, 12:15])
        if n_l:
            b = b.at[6:, 12:14].set(g_l)
        m = 7 + n_r  # φ = [x (6), r (n_r), 1]
        n_bl = 0 if bl is None else 4
        n_o = m + 12 + n_bl
        i6 = jnp.eye(6, dtype=dtype)
        out_f = jnp.zeros((n_o, n_f), dtype).at[:12, :12].set(jnp.eye(12, dtype=dtype))
        out_f = out_f.at[m:m + 6, :6].set(i6).at[m + 6:m + 12, :6].set(p_mat)
        out_s = jnp.zeros((n_o, n_s), dtype).at[12:12 + n_l, 6:].set(jnp.eye(n_l, dtype=dtype))
        out_s = out_s.at[m:m + 6, :6].set(-i6).at[m + 6:m + 12, :6].set(-p_mat)
        if n_bl:
            out_f = out_f.at[m + 12:, n_f - 4:].set(jnp.eye(4, dtype=dtype))
        out_c = jnp.zeros(n_o, dtype).at[m - 1].set(1.0)
        return FrontEnd(readout=readout, a=a, b=b, out_s=out_s, out_f=out_f, out_c=out_c)

    def linear_state(self, state: MRACState):
        return jnp.concatenate([state.x_ref, state.lag])

    def with_linear_state(self, state: MRACState, s):
        return dataclasses.replace(state, x_ref=s[:6], lag=s[6:])

    def step_front(self, state: MRACState, out, dt):
        d = self.design
        _, gains0, half, gam, _, _, _ = state.discrete
        m = state.gains.shape[0]
        phi, err, pe, u_bl = split(out, (m, 6, 6, out.shape[0] - m - 12))
        tau = jnp.sum(phi[:, None] * state.gains, axis=0)  # K̂_xᵀ x + K̂_rᵀ r − Θ̂ᵀ Φ
        u = d.allocate(tau)
        if u_bl.shape[0]:
            u = u + u_bl

        # Adaptation (forward Euler at the controller rate), frozen near saturation.
        freeze, epb, rate, leak = _rate(u, err, pe, d.peak_force, self.dead_zone ** 2,
                                        self.sigma, dt)
        # All three laws and the box projection about the initial estimates, in one update.
        gains = _adapt(state.gains, phi, epb, rate, leak, gam, gains0, half)
        new = MRACState(x_ref=state.x_ref, gains=gains, error=err, x=phi[:6], freeze=freeze,
                        lag=state.lag, discrete=state.discrete)
        return u, new

    def step(self, state: MRACState, meas, dt):
        return self.step_via_front_end(state, meas, dt)


RATES = ("gamma_x", "gamma_r", "gamma_theta")
"""The adaptation rates of an `AdaptiveLaw`, by field name."""


def ablations(law: AdaptiveLaw, rate_factor: float = 3.0, box_factor: float = 10.0) -> dict:
    """The adaptive law with each of its parts changed in turn, to measure on a ride what each
    part does: ``{label: law}`` with the law as designed; adaptation off (every rate 0: with a
    baseline, the baseline alone); every rate × `rate_factor`; no saturation freeze (the freeze
    factor 1 at any force); every projection box × `box_factor`; no dead zone; no
    e-modification. A part that is off in the design is left out of the last two."""
    zero = {g: jnp.zeros_like(getattr(law, g)) for g in RATES}

    def rates(values):
        return eqx.tree_at(lambda c: tuple(getattr(c, g) for g in RATES), law,
                           tuple(values[g] for g in RATES))

    out = {
        "as designed": law,
        "adaptation off (Γ = 0)": rates(zero),
        f"every rate × {rate_factor:g}": rates({g: getattr(law, g) * rate_factor
                                                for g in RATES}),
        # A peak force beyond any command: the freeze factor is 1 throughout.
        "no saturation freeze": eqx.tree_at(lambda c: c.design.peak_force, law,
                                            jnp.full_like(law.design.peak_force, 1e12)),
        f"projection boxes × {box_factor:g}": eqx.tree_at(
            lambda c: (c.bound_x, c.bound_r, c.bound_theta), law,
            (law.bound_x * box_factor, law.bound_r * box_factor, law.bound_theta * box_factor)),
    }
    if np.any(np.asarray(law.dead_zone) > 0):
        out["no dead zone"] = eqx.tree_at(lambda c: c.dead_zone, law,
                                          jnp.zeros_like(law.dead_zone))
    if np.any(np.asarray(law.sigma) > 0):
        out["no e-modification"] = eqx.tree_at(lambda c: c.sigma, law, jnp.zeros_like(law.sigma))
    return out


def projection_bounds(design: DesignModel, a21, a22, b_r, uncertainty):
    """Projection half-widths ``(bound_x, bound_r)``, (6, 3) and (n_r, 3), for a reference model
    with acceleration row ``(A_21, A_22, B_r)`` (`AdaptiveLaw.reference_accel`).

    Each entry of K̂_x and K̂_r may move from its initial value by at most the change of the
    matching gains (`AdaptiveLaw.ideal_gains`: ``K + M A_21``, ``C + M A_22``, ``M B_r − [C, 0]``)
    that a relative change `uncertainty` of the compartment's M, K and C can cause; entry
    ``(i, j)`` of a symmetric matrix A is scaled by ``√(A_ii A_jj)`` so that the couplings a CG
    shift creates can be learnt. ``B_r`` enters as ``√(B_r² + floor²)`` with a floor of 1 1/s on
    the velocity columns and 0.2 on the body-acceleration ones (columns 3–5), so that the
    feedforward can adapt where ``B_r = 0`` and the bound stays a smooth function of the design
    variables.
    """
    def scale(a):
        d = jnp.sqrt(jnp.abs(jnp.diag(a)))
        return jnp.outer(d, d)

    n_r = jnp.shape(b_r)[1]
    m_s, k_s, c_s = scale(design.mass), scale(design.stiffness), scale(design.damping)
    bound_x = uncertainty * jnp.concatenate(
        [k_s + m_s @ jnp.abs(a21), c_s + m_s @ jnp.abs(a22)], axis=1).T
    floor = jnp.concatenate([jnp.ones((3, 3)), jnp.full((3, 3), 0.2),
                             jnp.ones((3, n_r - 6))], axis=1)
    bound_r = uncertainty * (jnp.concatenate([c_s, jnp.zeros((3, n_r - 3))], axis=1)
                             + m_s @ jnp.sqrt(b_r ** 2 + floor ** 2)).T
    return bound_x, bound_r


class MRAC(AdaptiveLaw):
    """Model-reference adaptive controller (see the module docstring).

    Build it with `MRAC.from_params(params, ...)` from the parameters the designer believes in
    (the nominal load); the true plant may differ.
    """

    lam: jax.Array = eqx.field(converter=_f)
    """(3,) reference natural frequencies λ for heave, pitch, roll (rad/s)."""
    zeta: jax.Array = eqx.field(converter=_f)
    """(3,) reference damping ratios ζ_r (-)."""
    k_ff: jax.Array = eqx.field(converter=_f)
    """(3, 6 + 2 n_preview) reference feedforward from ``r = [v_b, a_b, ℓ]`` (1/s, -, 1/s)."""
    preview_pole: jax.Array = eqx.field(converter=_f, default=DEFAULT_PREVIEW_POLE)
    """Pole ``a`` of the preview bank's lags (rad/s)."""
    n_preview: int = eqx.field(static=True, default=0)
    """Lags per input of the front-to-rear preview bank (0: none)."""

    @property
    def n_r(self):
        """Length of the measured signal ``r = [v_b, a_b, ℓ]``."""
        return 6 + 2 * self.n_preview

    @classmethod
    def from_params(cls, params: P.Params | None = None, *, lam=DEFAULT_LAM, zeta=DEFAULT_ZETA,
                    k_ff=None, q=(1.0,) * 6, gamma_x=DEFAULT_GAMMA, gamma_r=DEFAULT_GAMMA,
                    gamma_theta=DEFAULT_GAMMA, uncertainty=0.2, bound_theta=2000.0,
                    sigma=0.0, dead_zone=0.0, n_preview=0, preview_pole=DEFAULT_PREVIEW_POLE):
        """MRAC designed on the nominal parameters `params` (default: the paper's).

        **Arguments:**

        - `lam`, `zeta`: reference-model natural frequency (rad/s) and damping ratio per axis
          (defaults `DEFAULT_LAM`, `DEFAULT_ZETA`: 0.5 Hz, critically damped).
        - `k_ff`: (3, 6) reference feedforward from ``[v_b, a_b]``; zero by default.
        - `q`: diagonal of the Lyapunov weight Q.
        - `gamma_*`: adaptation rates (0 switches adaptation off); default `DEFAULT_GAMMA`.
        - `uncertainty`: relative uncertainty u of the compartment's mass matrix, air springs and
          dampers that the projection allows (`projection_bounds`).
        - `bound_theta`: projection half-width of Θ̂ (N and N m: the load bias).
        - `sigma`, `dead_zone`: e-modification gain and dead zone (0: off).
        - `n_preview`, `preview_pole`: lags per input of the front-to-rear preview bank (0: none)
          and their pole (rad/s); `k_ff` then has ``6 + 2 n_preview`` columns.
        """
        params = P.Params() if params is None else params
        for name, v in dict(lam=lam, zeta=zeta, k_ff=k_ff, q=q, gamma_x=gamma_x, gamma_r=gamma_r,
                            gamma_theta=gamma_theta, uncertainty=uncertainty,
                            bound_theta=bound_theta, sigma=sigma, dead_zone=dead_zone,
                            preview_pole=preview_pole).items():
            _numbers(name, v)
        check_range("MRAC uncertainty", uncertainty, NONNEGATIVE, "-",
                    "It is the relative uncertainty of M, K and C the projection allows.")
        design = design_model(params)
        for name, v in (("lam", lam), ("zeta", zeta)):
            v = jnp.asarray(v)
            if jnp.ndim(v) > 1 or jnp.size(v) not in (1, 3):
                raise ValueError(f"MRAC.{name} has shape {jnp.shape(v)}; give a scalar or one "
                                 "value per axis (heave, pitch, roll), shape (3,).")
        lam = jnp.broadcast_to(_f(lam), (3,))
        zeta = jnp.broadcast_to(_f(zeta), (3,))
        n_preview = integer("MRAC.n_preview", n_preview, low=0, fix="0: no preview bank")
        n_r = 6 + 2 * n_preview
        k_ff = jnp.zeros((3, n_r)) if k_ff is None else _f(k_ff)
        if jnp.shape(k_ff) != (3, n_r):
            raise ValueError(f"MRAC k_ff has shape {jnp.shape(k_ff)}; with n_preview = "
                             f"{n_preview} it must be (3, {n_r}).")
        bound_x, bound_r = projection_bounds(design, -jnp.diag(lam ** 2),
                                             -jnp.diag(2 * zeta * lam), k_ff, uncertainty)
        return cls(design=design, lam=lam, zeta=zeta, k_ff=k_ff, q=jnp.broadcast_to(_f(q), (6,)),
                   gamma_x=gamma_x, gamma_r=gamma_r, gamma_theta=gamma_theta,
                   bound_x=bound_x, bound_r=bound_r, bound_theta=bound_theta, sigma=sigma,
                   dead_zone=dead_zone, preview_pole=preview_pole, n_preview=n_preview)

    def __check_init__(self):
        for name, shape in (("lam", (3,)), ("zeta", (3,)), ("k_ff", (3, self.n_r)),
                            ("q", (6,))):
            if jnp.shape(getattr(self, name)) != shape:
                raise ValueError(f"MRAC.{name} has shape {jnp.shape(getattr(self, name))}; "
                                 f"it must be {shape}.")
        for name, (rule, unit) in SETTING_RULES.items():
            check_range(f"MRAC.{name}", getattr(self, name), rule, unit)  # tracers: skipped

    def reference_accel(self):
        """Per axis an ideal compartment on a soft spring with skyhook damping:
        ``A_21 = −diag(λ²)``, ``A_22 = −diag(2 ζ_r λ)``, ``B_r = K_ff``."""
        return -jnp.diag(self.lam ** 2), -jnp.diag(2 * self.zeta * self.lam), self.k_ff

    def _lags(self, dt):
        # The preview bank: two identical chains (heave-like, roll-like input) of n lags.
        n = self.n_preview
        if not n:
            return super()._lags(dt)
        a = self.preview_pole
        dtype = a.dtype
        chain = a * (jnp.eye(n, k=-1, dtype=dtype) - jnp.eye(n, dtype=dtype))
        b_chain = a * jnp.eye(n, 1, dtype=dtype)
        eye2 = jnp.eye(2, dtype=dtype)
        phi_l, g_l, _, _ = c2d(jnp.kron(eye2, chain), jnp.kron(eye2, b_chain),
                               jnp.zeros((2 * n, 0), dtype), dt)
        return phi_l, g_l


def lyapunov_function(ctrl: AdaptiveLaw, states: MRACState, true_design: DesignModel):
    """``V`` at every sample of a trajectory of MRAC states (of an `MRAC` or an augmentation),
    given the true compartment.

    ``V = eᵀPe + tr(K̃_xᵀΓ_x⁻¹K̃_xΛ) + tr(K̃_rᵀΓ_r⁻¹K̃_rΛ) + tr(Θ̃ᵀΓ_Θ⁻¹Θ̃Λ)``, ``Λ = M⁻¹``,
    pairing the error of sample k with the estimates used at sample k (those computed at k − 1,
    the initial ones at k = 0). `states` is `Trajectory.controller_state`. Needs nonzero rates.
    """
    p_mat = ctrl.lyapunov_p()
    kx0, kr0, th0 = ctrl.initial_gains()

    def used(first, series):
        return jnp.concatenate([first[None], series[:-1]])

    states = eqx.tree_at(lambda s: s.gains, states,
                         used(jnp.concatenate([kx0, kr0, -th0]), states.gains))
    kx_s, kr_s, th_s = ctrl.ideal_gains(true_design)
    lam = _linalg.inv(true_design.mass)
    gx = jnp.broadcast_to(ctrl.gamma_x, (6,))
    gr = jnp.broadcast_to(ctrl.gamma_r, (ctrl.n_r,))

    def one(s):
        kx = s.k_x - kx_s
        kr = s.k_r - kr_s
        th = s.theta - th_s
        v = s.error @ p_mat @ s.error
        v += jnp.trace(kx.T @ (kx / gx[:, None]) @ lam)
        v += jnp.trace(kr.T @ (kr / gr[:, None]) @ lam)
        v += jnp.trace(th.T @ th @ lam) / ctrl.gamma_theta
        return v

    return jax.vmap(one)(states)


# ----------------------------------------------------------------------------------------------
# Registration: the MRAC's tunables (its default design space, model.md §6)

_TWO_PI = 2 * math.pi
K_FF_LIMITS = (20.0, 2.0)
"""Optimizer bounds of the feedforward ``|K_ff|``: 20 1/s on the body-velocity and preview-lag
columns, 2 (-) on the body-acceleration columns."""


def _k_ff_units(shape):
    """Units of the feedforward's entries: columns 3–5 multiply the body acceleration (-), the
    others a velocity (1/s)."""
    return ["-" if len(shape) == 2 and 3 <= j < 6 else "1/s" for _, j in np.ndindex(*shape)]


def _k_ff_tunable(n_preview: int = 0) -> Tunable:
    v, a = K_FF_LIMITS
    hi = np.concatenate([np.full((3, 3), v), np.full((3, 3), a), np.full((3, 2 * n_preview), v)],
                        axis=1)
    return Tunable("k_ff", np.zeros((3, 6 + 2 * n_preview)), -hi, hi, "linear", "1/s | -",
                   "MRAC reference feedforward (body velocity, acceleration, preview lags)",
                   FINITE, element_units=_k_ff_units)


def _gamma(name, label):
    return Tunable(name, DEFAULT_GAMMA, 1e4, 1e8, "log", "-", label, NONNEGATIVE)


TUNABLES = (
    Tunable("lam", np.full(3, DEFAULT_LAM), _TWO_PI * 0.1, _TWO_PI * 3.0, "log", "rad/s",
            "MRAC reference natural frequency", POSITIVE),
    Tunable("zeta", np.full(3, DEFAULT_ZETA), 0.3, 3.0, "log", "-",
            "MRAC reference damping ratio", POSITIVE),
    _k_ff_tunable(0),
    Tunable("preview_pole", DEFAULT_PREVIEW_POLE, _TWO_PI * 0.2, _TWO_PI * 10.0, "log", "rad/s",
            "MRAC preview-bank pole", POSITIVE, in_space=False),
    _gamma("gamma_x", "MRAC adaptation rate Gamma_x"),
    _gamma("gamma_r", "MRAC adaptation rate Gamma_r"),
    _gamma("gamma_theta", "MRAC adaptation rate Gamma_theta"),
)
"""The MRAC's tunables: reference model (λ, ζ_r per axis), feedforward K_ff, preview-bank pole
and the three adaptation rates. Defaults are the paper's design; bounds those of model.md §6."""


def _space(preview_lags: int = 0) -> tuple:
    """The MRAC's default design variables with `preview_lags` lags per input in the preview
    bank: the feedforward gets their columns, and the bank's pole becomes a variable."""
    lags = integer("preview_lags", preview_lags, low=0, high=16, fix="0: no preview bank")
    out = []
    for t in TUNABLES:
        if t.name == "k_ff":
            out.append(_k_ff_tunable(lags))
        elif t.name == "preview_pole":
            if lags:
                out.append(dataclasses.replace(t, in_space=True))
        else:
            out.append(t)
    return tuple(out)


def _build(params, *, k_ff, **settings) -> MRAC:
    """`MRAC.from_params` on `params`; the preview bank's size follows from the feedforward's
    columns, ``6 + 2 N``."""
    shape = jnp.shape(k_ff)
    n_preview = max((shape[1] - 6) // 2, 0) if len(shape) == 2 else 0
    return MRAC.from_params(params, k_ff=k_ff, n_preview=n_preview, **settings)


SPEC = register(ControllerSpec(
    name="mrac", cls=MRAC, build=_build, tunables=TUNABLES, space=_space,
    options=("preview_lags",),
    summary="model-reference adaptive control of heave, pitch and roll (the paper's §5)"))
