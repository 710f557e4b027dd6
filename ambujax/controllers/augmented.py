"""A fixed baseline with an adaptive augmentation: static output feedback + MRAC.

The Lavretsky–Wise architecture of adaptive flight control, on the compartment: a fixed,
tunable baseline does the work with the load it was designed for, and an MRAC adapts *around*
it, only as far as the true compartment (its mass, CG, air springs, a passenger who joins during
the ride) differs from the nominal one.

**Baseline.** The static output feedback of `ambujax.controllers.output_feedback`,
``u_bl = −K y`` with ``y = [stroke, stroke rate, compartment velocity, body velocity]`` at the four
mounts and ``K`` (4, 16). The mount readings are exact linear functions of the design model's
state ``x = [p, v]`` and the body velocity ``v_b`` (`ambujax.controllers.design_model`:
``stroke = S p``, ``stroke rate = S (v − v_b)``, ``compartment velocity = S v``, ``body velocity =
S v_b``), so the baseline acts on the compartment through the virtual inputs ``τ_bl = Sᵀ u_bl =
K_bxᵀ x + K_brᵀ r`` with

    K_bxᵀ = −Sᵀ [K_1 S,  (K_2 + K_3) S],      K_brᵀ = [Sᵀ (K_2 − K_4) S,  0]

(``K_1 … K_4`` the gain's four column blocks, ``r = [v_b, a_b]``). What the four motor forces do
beyond ``τ`` (their warp, ``Sᵀ u = 0``) moves neither rigid body.

**Reference model: the nominal closed loop under the baseline.** With the nominal compartment
``M, K, C`` of the design model,

    ṗ_r = v_r − v_b,
    M v̇_r = −K p_r − C (v_r − v_b) + τ_bl(x_r, r) + M K_ff r,

i.e. the acceleration row ``A_21 = M⁻¹ (K_bp − K)``, ``A_22 = M⁻¹ (K_bv − C)``, ``B_r = M⁻¹ ([C,
0] + K_brᵀ) + K_ff`` (``K_bp``, ``K_bv`` the position and velocity blocks of ``K_bxᵀ``), with an
optional feedforward ``K_ff`` (3, 6; zero by default) on top. It must be stable (checked on
concrete values when the controller is built): it is what the compartment does when the load is
the nominal one.

**Augmentation.** ``u = u_bl + allocate(τ_ad)``, ``τ_ad = K̂_xᵀ x + K̂_rᵀ r − Θ̂ᵀ Φ`` with the
adaptive laws, projection, freeze, dead zone and e-modification of the MRAC
(`ambujax.controllers.mrac.AdaptiveLaw`, whose Lyapunov argument holds unchanged: the baseline is
a known part of the plant's input). The matching gains of the nominal compartment are zero, so the
estimates start at zero: with the nominal load and Γ = 0 the controller *is* the baseline, bit
for bit. The projection box about zero is the change of the matching gains that a ±`uncertainty`
change of M, K and C can cause (`ambujax.controllers.mrac.projection_bounds`).

Registered as ``"sof_mrac"``; its tunables are the baseline gain, the feedforward and the three
adaptation rates, tuned with the air spring and the damper by the design optimizer.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _linalg
from .. import params as P
from .._checks import NONNEGATIVE, check_range, is_traced
from .design_model import DesignModel, design_model
from .mrac import (DEFAULT_GAMMA, SETTING_RULES, TUNABLES as MRAC_TUNABLES, AdaptiveLaw,
                   _f, _k_ff_tunable, _numbers, projection_bounds)
from .output_feedback import SIGNALS, OutputFeedback, default_gain
from .output_feedback import SPEC as SOF_SPEC
from .registry import ControllerSpec, register

_RULES = {k: SETTING_RULES[k] for k in ("k_ff", "q", "gamma_x", "gamma_r", "gamma_theta",
                                        "bound_x", "bound_r", "bound_theta", "sigma",
                                        "dead_zone")}


def baseline_modal_gains(design: DesignModel, gain):
    """``(K_bx, K_br)``, (6, 3) and (6, 3): the static output feedback `gain` (4, 16) as the
    design model sees it, ``τ_bl = Sᵀ u_bl = K_bxᵀ x + K_brᵀ r`` (module docstring)."""
    s = design.s
    k1, k2, k3, k4 = (gain[:, 4 * i:4 * i + 4] for i in range(4))

    def modal(k):
        return s.T @ k @ s

    k_bx_t = -jnp.concatenate([modal(k1), modal(k2 + k3)], axis=1)
    k_br_t = jnp.concatenate([modal(k2 - k4), jnp.zeros((3, 3), s.dtype)], axis=1)
    return k_bx_t.T, k_br_t.T


class AugmentedMRAC(AdaptiveLaw):
    """Static output feedback with an MRAC augmentation (see the module docstring).

    Build it with `AugmentedMRAC.from_params(params, gain=...)` from the parameters the designer
    believes in (the nominal load).
    """

    baseline: OutputFeedback
    """The fixed baseline ``u_bl = −K y``."""
    k_ff: jax.Array = eqx.field(converter=_f)
    """(3, 6) feedforward of the reference model from ``r = [v_b, a_b]`` (1/s, -), on top of
    the baseline's closed loop."""

    @property
    def n_r(self):
        """Length of the measured signal ``r = [v_b, a_b]``."""
        return 6

    @classmethod
    def from_params(cls, params: P.Params | None = None, *, gain=None, k_ff=None,
                    q=(1.0,) * 6, gamma_x=DEFAULT_GAMMA, gamma_r=DEFAULT_GAMMA,
                    gamma_theta=DEFAULT_GAMMA, uncertainty=0.2, bound_theta=2000.0,
                    sigma=0.0, dead_zone=0.0):
        """The augmented controller designed on the nominal parameters `params` (default: the
        paper's).

        **Arguments:**

        - `gain`: the baseline's (4, 16) output-feedback gain (default
          `ambujax.controllers.output_feedback.default_gain`, the skyhook).
        - `k_ff`: (3, 6) reference feedforward from ``[v_b, a_b]``; zero by default.
        - the others as `ambujax.MRAC.from_params`: Lyapunov weight `q`, adaptation rates
          `gamma_*` (0 switches a law off), projection `uncertainty` and `bound_theta`,
          e-modification `sigma`, `dead_zone`.
        """
        params = P.Params() if params is None else params
        for name, v in dict(k_ff=k_ff, q=q, gamma_x=gamma_x, gamma_r=gamma_r,
                            gamma_theta=gamma_theta, uncertainty=uncertainty,
                            bound_theta=bound_theta, sigma=sigma, dead_zone=dead_zone).items():
            _numbers(name, v)
        check_range("AugmentedMRAC uncertainty", uncertainty, NONNEGATIVE, "-",
                    "It is the relative uncertainty of M, K and C the projection allows.")
        baseline = OutputFeedback(default_gain() if gain is None else gain)
        design = design_model(params)
        k_ff = jnp.zeros((3, 6)) if k_ff is None else _f(k_ff)
        if jnp.shape(k_ff) != (3, 6):
            raise ValueError(f"AugmentedMRAC.k_ff has shape {jnp.shape(k_ff)}; it must be "
                             "(3, 6): heave, pitch, roll from [v_b, a_b].")
        a21, a22, b_r = _reference_accel(design, baseline.gain, k_ff)
        if not any(is_traced(x) for x in (a21, a22)):
            a_r = np.block([[np.zeros((3, 3)), np.eye(3)], [np.asarray(a21), np.asarray(a22)]])
            worst = float(np.max(np.linalg.eigvals(a_r).real))
            if not worst < 0:
                raise ValueError(
                    f"AugmentedMRAC: the baseline gain leaves the nominal compartment unstable "
                    f"(largest real part of the reference model's poles {worst:.4g} 1/s >= 0); "
                    "the reference model is the nominal closed loop under the baseline and must "
                    "be stable. Reduce the positive stroke and velocity gains (a stable choice: "
                    "output_feedback.default_gain()).")
        bound_x, bound_r = projection_bounds(design, a21, a22, b_r, uncertainty)
        return cls(design=design, baseline=baseline, k_ff=k_ff, q=jnp.broadcast_to(_f(q), (6,)),
                   gamma_x=gamma_x, gamma_r=gamma_r, gamma_theta=gamma_theta, bound_x=bound_x,
                   bound_r=bound_r, bound_theta=bound_theta, sigma=sigma, dead_zone=dead_zone)

    def __check_init__(self):
        for name, shape in (("k_ff", (3, 6)), ("q", (6,))):
            if jnp.shape(getattr(self, name)) != shape:
                raise ValueError(f"AugmentedMRAC.{name} has shape "
                                 f"{jnp.shape(getattr(self, name))}; it must be {shape}.")
        for name, (rule, unit) in _RULES.items():
            check_range(f"AugmentedMRAC.{name}", getattr(self, name), rule, unit)

    def reference_accel(self):
        """The nominal closed loop under the baseline, plus ``K_ff`` (module docstring)."""
        return _reference_accel(self.design, self.baseline.gain, self.k_ff)

    def baseline_gains(self):
        return baseline_modal_gains(self.design, self.baseline.gain)

    def baseline_readout(self):
        return self.baseline.readout()

    def initial_gains(self):
        """Zero: the matching gains of the nominal compartment (the baseline alone)."""
        dtype = self.q.dtype
        return (jnp.zeros((6, 3), dtype), jnp.zeros((6, 3), dtype), jnp.zeros((1, 3), dtype))


def _reference_accel(design: DesignModel, gain, k_ff):
    m_inv = _linalg.inv(design.mass)
    k_bx, k_br = baseline_modal_gains(design, gain)
    kb = k_bx.T
    a21 = m_inv @ (kb[:, :3] - design.stiffness)
    a22 = m_inv @ (kb[:, 3:] - design.damping)
    b_r = m_inv @ (jnp.concatenate([design.damping, jnp.zeros((3, 3), kb.dtype)], axis=1)
                   + k_br.T) + k_ff
    return a21, a22, b_r


def _build(params, *, gain, k_ff, **settings) -> AugmentedMRAC:
    return AugmentedMRAC.from_params(params, gain=gain, k_ff=k_ff, **settings)


_GAIN = SOF_SPEC.tunable("gain")
TUNABLES = (_GAIN, _k_ff_tunable(0)) + tuple(
    t for t in MRAC_TUNABLES if t.name.startswith("gamma_"))
"""The augmented controller's tunables: the baseline gain (as ``sof.gain``), the reference
feedforward and the three adaptation rates (as the MRAC's)."""

SPEC = register(ControllerSpec(
    name="sof_mrac", cls=AugmentedMRAC, build=_build, tunables=TUNABLES,
    summary="static output feedback (" + ", ".join(SIGNALS) + ") with an MRAC augmentation "
            "around it (Lavretsky-Wise)"))
