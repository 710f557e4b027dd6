"""Exact discretization of continuous linear time-invariant systems.

The plant, the ISO 2631 weighting filters and anything else linear in ambujax is integrated
between samples by the matrix exponential, computed inside JAX so that it is differentiable with
respect to every entry of the continuous-time matrices.

Two kinds of input are distinguished:

* **zero-order hold** inputs ``u`` (held constant over a sample interval, e.g. motor forces
  computed by a sampled controller), and
* **first-order hold** inputs ``w`` (linearly interpolated between samples, e.g. road heights
  under the wheels or a sampled acceleration signal). For piecewise-linear signals this is exact.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax.scipy.linalg import expm


def c2d(a, b_zoh, b_foh, dt):
    """Discretize ``ẋ = A x + B_zoh u + B_foh w(t)`` exactly over one sample interval ``dt``.

    **Arguments:**

    - `a`: `(n, n)` continuous state matrix.
    - `b_zoh`: `(n, m)` input matrix of the zero-order-hold inputs (`m` may be 0).
    - `b_foh`: `(n, p)` input matrix of the first-order-hold inputs (`p` may be 0).
    - `dt`: sample interval (s).

    **Returns:** `(phi, g_u, g_0, g_1)` such that
    `x[k+1] = phi x[k] + g_u u[k] + g_0 w[k] + g_1 w[k+1]`, exact when `u` is constant and `w`
    is linear on `[t_k, t_{k+1}]`.
    """
    n = a.shape[0]
    m = b_zoh.shape[1]
    p = b_foh.shape[1]
    dtype = jnp.result_type(a, b_zoh, b_foh, dt)
    size = n + m + 2 * p
    # Augmented state [x, u, w, w'] with u' = 0, w' = s (slope), s' = 0.
    big = jnp.zeros((size, size), dtype)
    big = big.at[:n, :n].set(a)
    big = big.at[:n, n : n + m].set(b_zoh)
    big = big.at[:n, n + m : n + m + p].set(b_foh)
    big = big.at[n + m : n + m + p, n + m + p :].set(jnp.eye(p, dtype=dtype))
    e = expm(big * dt)
    phi = e[:n, :n]
    g_u = e[:n, n : n + m]
    g_w = e[:n, n + m : n + m + p]
    g_s = e[:n, n + m + p :]
    # w(t) = w_k + s (t - t_k) with s = (w_{k+1} - w_k) / dt.
    g_1 = g_s / dt
    g_0 = g_w - g_1
    return phi, g_u, g_0, g_1
