"""Modal analysis and frequency response of the ambulance model.

* `modes`: eigenvalues of the state matrix as natural frequencies and damping ratios (the
  convention of MATLAB's and python-control's ``damp``: a complex pair is one mode with
  ``ω_n = |λ|``, ``ζ = −Re λ / |λ|``; a real pole is reported on its own with ``ζ = 1``, marked
  overdamped), each labelled by the DOF that holds most of its kinetic energy.
* `undamped_frequencies`: ``√eig(M⁻¹K)`` from the symmetric generalized eigenproblem (smooth,
  differentiable with `jax.grad`).
* `transmissibility`: the frequency response from the road to the patient, computed from the
  state space, for a vehicle at a given speed (the rear axle sees the front's road after
  wheelbase/speed; both tracks identical), optionally ISO-weighted.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import model as _model
from . import params as P


def undamped_frequencies(model: _model.Model):
    """Undamped natural frequencies (Hz), ascending, from ``K φ = ω² M φ``. Differentiable."""
    chol = jnp.linalg.cholesky(model.mass)
    linv_k = jax.scipy.linalg.solve_triangular(chol, model.stiffness, lower=True)
    sym = jax.scipy.linalg.solve_triangular(chol, linv_k.T, lower=True)
    sym = 0.5 * (sym + sym.T)
    w2 = jnp.linalg.eigh(sym)[0]
    return jnp.sqrt(jnp.clip(w2, 0.0)) / (2 * jnp.pi)


def modes(model: _model.Model) -> list[dict]:
    """Damped modes of `model`, sorted by natural frequency (host-side, for reports).

    **Returns:** a list of dicts with ``frequency_hz`` (undamped natural frequency of the pole
    pair, Hz), ``damped_frequency_hz`` (Hz), ``damping_ratio`` (-), ``overdamped`` (bool: a real
    pole), ``dominant_dof`` (name of the coordinate with the largest kinetic-energy share),
    ``energy_share`` (that share) and ``shape`` (dict DOF -> normalized modal amplitude).
    """
    ss = _model.state_space(model)
    a = np.asarray(ss.a, dtype=float)
    lam, vec = np.linalg.eig(a)
    n = model.n_dof
    m_diag = np.diag(np.asarray(model.mass, dtype=float))
    out = []
    for i in range(lam.size):
        li = lam[i]
        if li.imag < -1e-9 * max(abs(li), 1.0):
            continue  # the conjugate of a pair already reported
        phi = vec[:n, i]
        energy = np.abs(phi) ** 2 * m_diag
        energy = energy / energy.sum()
        k = int(np.argmax(energy))
        ref = phi[k]
        shape = np.real(phi / ref) if abs(ref) > 0 else np.real(phi)
        wn = abs(li)
        real = abs(li.imag) <= 1e-9 * max(wn, 1.0)
        out.append({
            "frequency_hz": float(wn / (2 * np.pi)),
            "damped_frequency_hz": float(abs(li.imag) / (2 * np.pi)),
            "damping_ratio": 1.0 if real else float(-li.real / wn),
            "overdamped": bool(real),
            "dominant_dof": model.dofs[k],
            "energy_share": float(energy[k]),
            "shape": {d: float(s) for d, s in zip(model.dofs, shape)},
        })
    out.sort(key=lambda d: d["frequency_hz"])
    return out


def frequency_response(ss: _model.StateSpace, out: _model.Output, f_hz, inputs="road"):
    """Complex frequency response ``out(jω)`` per input, shape ``f.shape + (k, 4)``.

    `inputs` is ``"road"`` (per unit road height at each wheel) or ``"force"`` (per unit motor
    force).
    """
    if inputs not in ("road", "force"):
        raise ValueError(f"inputs={inputs!r}: choose 'road' or 'force'.")
    b, d = (ss.b_r, out.d_r) if inputs == "road" else (ss.b_u, out.d_u)
    f = jnp.asarray(f_hz, float)
    s = 2j * jnp.pi * f.reshape(-1)
    n = ss.a.shape[0]
    eye = jnp.eye(n, dtype=complex)
    solve = jax.vmap(lambda si: jnp.linalg.solve(si * eye - ss.a, b.astype(complex)))
    h = jnp.einsum("kn,fnm->fkm", out.c.astype(complex), solve(s)) + d[None]
    return h.reshape(f.shape + h.shape[1:])


def transmissibility(params: P.Params, f_hz, *, config="isolated", speed=20.0 / 3.6,
                     point="pelvis", weighting=None):
    """Road-to-patient displacement transmissibility ``|z_patient / z_road|`` (-) at `f_hz`.

    The same harmonic road acts on both tracks; the rear axle sees it delayed by
    ``wheelbase / speed`` (m / (m/s)). Equal to the acceleration ratio. With ``weighting``
    (e.g. ``"Wk"``) the patient's acceleration is weighted, i.e. the result is
    ``|W(f)| · |z_patient / z_road|``. `point` is ``"pelvis"`` or ``"head"``.
    """
    if point not in ("pelvis", "head"):
        raise ValueError(f"point={point!r}: choose 'pelvis' or 'head'.")
    model = _model.build_model(params, config)
    ss = _model.state_space(model)
    rows = model.patient_rows[:1] if point == "pelvis" else model.patient_rows[1:]
    h = frequency_response(ss, _model.displacement_output(model, rows), f_hz)[..., 0, :]
    f = jnp.asarray(f_hz, float)
    delay = params.geometry.wheelbase / speed
    phase_rear = jnp.exp(-2j * jnp.pi * f * delay)
    total = h[..., 0] + h[..., 1] + (h[..., 2] + h[..., 3]) * phase_rear
    mag = jnp.abs(total)
    if weighting is not None:
        from .comfort import weighting_response

        mag = mag * jnp.abs(weighting_response(weighting, f))
    return mag
