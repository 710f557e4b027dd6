"""The compartment design model shared by the model-based controllers (state feedback, MRAC).

A controller does not know the whole vehicle, nor the true load. What it does know is the AVI
geometry and what its sensors read; with those it can describe the *compartment* exactly:

Take the compartment's heave, pitch and roll at the **centre of the AVI rectangle** (a fixed,
known point; the CG moves with the load) as ``q = [z, θ, φ]``. The four mounts move by
``S q`` with the geometric matrix ``S`` (4 x 3, rows ``[1, −Δx_i, Δy_i]``). The four motor
forces ``u`` act on these coordinates as the virtual inputs ``τ = Sᵀ u`` (heave force N, pitch and
roll moments N m), and the minimum-norm allocation ``u = S (SᵀS)⁻¹ τ`` inverts it. The body's
motion at the mounts projects to ``q_b`` the same way (the body is rigid, so four mount readings
lie on one plane). With the relative motion ``p = q − q_b`` (from the stroke encoders) and the
absolute velocity ``v = q̇`` (from the compartment IMU):

    ṗ = v − v_b
    M v̇ = −K p − C (v − v_b) + τ + d

where ``M = Tᵀ M_cg T`` is the compartment's mass matrix at the rectangle centre, ``K = Sᵀ
diag(K_a) S`` and ``C = Sᵀ diag(C_a) S`` the air springs and dampers, and ``d`` a constant
load (e.g. the weight of a passenger who joins during the ride). These equations hold exactly
for the full vehicle: the body's dynamics enter only through the measured ``p`` and ``v_b``.

`DesignModel` holds the geometry (fixed, from the nominal design) and a *nominal* ``M, K, C`` (from
a parameter set the designer believes in); the true values differ when the load changes, which
is what MRAC adapts to.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .. import _linalg
from .. import params as P


class DesignModel(eqx.Module):
    """Geometry and nominal dynamics of the compartment about the AVI rectangle centre."""

    s: jax.Array
    """(4, 3) mount displacements per unit ``[z, θ, φ]`` at the rectangle centre."""
    s_pinv: jax.Array
    """(3, 4) least-squares inverse of `s`: mount readings to ``[z, θ, φ]``."""
    alloc: jax.Array
    """(4, 3) minimum-norm allocation of virtual inputs ``τ`` to motor forces."""
    mass: jax.Array
    """(3, 3) nominal mass matrix at the rectangle centre (kg, kg m)."""
    stiffness: jax.Array
    """(3, 3) nominal air-spring stiffness at the rectangle centre (N/m, ...)."""
    damping: jax.Array
    """(3, 3) nominal AVI damping at the rectangle centre (N s/m, ...)."""
    peak_force: jax.Array
    """Motor peak force (N), which the controllers respect when adapting."""

    def to_modal(self, corners):
        """Four mount readings (…, 4) to ``[z, θ, φ]`` (…, 3) at the rectangle centre."""
        return _matvec(self.s_pinv, corners)

    def allocate(self, tau):
        """Virtual inputs ``τ`` (…, 3) to the four motor forces (…, 4)."""
        return _matvec(self.alloc, tau)

    def state_space(self):
        """``(A, B, E)`` of ``x = [p, v]``: ``ẋ = A x + B τ + E v_b`` (nominal values)."""
        m_inv = _linalg.inv(self.mass)
        z3 = jnp.zeros((3, 3), self.mass.dtype)
        i3 = jnp.eye(3, dtype=self.mass.dtype)
        a = jnp.block([[z3, i3], [-m_inv @ self.stiffness, -m_inv @ self.damping]])
        b = jnp.concatenate([z3, m_inv])
        e = jnp.concatenate([-i3, m_inv @ self.damping])
        return a, b, e


def _matvec(m, v):
    """``v @ m.T`` for a small matrix `m` (k, n) and `v` (…, n), as a multiply-and-sum: inside a
    controller's step XLA:CPU fuses this with the neighbouring operations, where a dot is an
    operation of its own (per-operation overhead dominates the step's time)."""
    return jnp.sum(v[..., None, :] * jnp.reshape(m, (1,) * (v.ndim - 1) + m.shape), axis=-1)


def geometric_matrix(params: P.Params):
    """``S`` (4, 3): mount displacements per unit heave, pitch, roll at the rectangle centre."""
    xm, ym = P.avi_mounts(params)
    xc, yc = P.avi_centre(params)
    return jnp.stack([jnp.ones_like(xm), -(xm - xc), ym - yc], axis=1)


def centre_mass_matrix(params: P.Params):
    """The compartment's (3, 3) mass matrix in heave, pitch, roll at the rectangle centre."""
    comp = P.compartment_rigid_body(params)
    xc, yc = P.avi_centre(params)
    dx, dy = comp.x - xc, comp.y - yc
    # CG coordinates from centre coordinates: z_cg = z − dx θ + dy φ.
    one, zero = jnp.ones_like(dx), jnp.zeros_like(dx)
    t = jnp.stack([jnp.stack([one, -dx, dy]), jnp.stack([zero, one, zero]),
                   jnp.stack([zero, zero, one])])
    m_cg = jnp.stack([
        jnp.stack([comp.mass, zero, zero]),
        jnp.stack([zero, comp.i_yy, -comp.i_xy]),
        jnp.stack([zero, -comp.i_xy, comp.i_xx]),
    ])
    return t.T @ m_cg @ t


def design_model(params: P.Params) -> DesignModel:
    """The compartment design model of `params` (its geometry, mass and air springs)."""
    s = geometric_matrix(params)
    sts = s.T @ s
    s_pinv = _linalg.solve(sts, s.T)
    k_a = P.air_spring_stiffness(params)
    c_a = jnp.broadcast_to(params.air_spring.damping, (4,))
    return DesignModel(
        s=s, s_pinv=s_pinv, alloc=s_pinv.T, mass=centre_mass_matrix(params),
        stiffness=s.T @ (k_a[:, None] * s), damping=s.T @ (c_a[:, None] * s),
        peak_force=params.motor.peak_force,
    )
