"""Exact discretization of continuous linear time-invariant systems.

The plant, the ISO 2631 weighting filters and anything else linear in ambujax is integrated
between samples by the matrix exponential, computed inside JAX so that it is differentiable with
respect to every entry of the continuous-time matrices.

Two kinds of input are distinguished:

* **zero-order hold** inputs ``u`` (held constant over a sample interval, e.g. motor forces
  computed by a sampled controller), and
* **first-order hold** inputs ``w`` (linearly interpolated between samples, e.g. road heights
  under the wheels or a sampled acceleration signal). For piecewise-linear signals this is exact.

**The matrix exponential** (`expm`) is scaling and squaring with a diagonal Padé approximant
(degree 13 in float64, 7 in float32), written here rather than taken from
`jax.scipy.linalg.expm`, whose squaring count comes from ``‖A‖₁`` alone and is capped at 16:
beyond ``‖A·dt‖₁ = 5.37 · 2¹⁷ ≈ 7.0e5`` it returns NaN, and well before that its squarings lose
digits (relative error 1.5e-7 at ``‖A·dt‖₁ = 4e5``, a 1e-6 m³ air spring). The augmented matrix
of a stiff design (a large AVI damping, a small air-spring volume, light wheels, stiff tyres) is
badly scaled and far from normal: ``K/M · dt`` in the velocity rows, ``dt`` in the position
rows. Here, as in Al-Mohy & Higham (2009, SIAM J. Matrix Anal. Appl. 31(3):970–989, the
algorithm of `scipy.linalg.expm`):

1. the matrix is **balanced** by an exact diagonal similarity of powers of two
   (``D⁻¹ A D``, `_balance`: no rounding);
2. the number of squarings ``s`` comes from the norms of *powers*,
   ``η = min(max(d₆, d₈), max(d₈, d₁₀))`` with ``d_k = ‖A^k‖₁^{1/k}`` (float32:
   ``min(max(d₄, d₆), max(d₆, d₈))``), which for these matrices is orders of magnitude below
   ``‖A‖₁`` (a 1e-12 m³ air spring: ``‖A·dt‖₁ = 4e11``, 8 squarings), plus the paper's ``ℓ``
   correction (more squarings where ``‖ |A|^{2m+1} ‖₁`` says the backward-error bound is not
   met), so the Padé approximant is always used inside its backward-error bound;
3. the ``s`` squarings run in a `jax.lax.scan` of `MAX_SQUARINGS` conditional steps. Under
   `jax.vmap` a condition becomes a select, so a batch pays for all of them: the whole
   exponential of the 47 x 47 matrix costs about 0.32 ms per design in a batch of 64
   (`jax.scipy.linalg.expm`: 0.19 ms), next to 14 ms for a 10 s MRAC ride
   (`benchmarks/bench_expm.py`: one `simulate` call from cold +3 %, a 64-design batch +3 %).

``s`` and ``D`` are picked from the values (no derivative flows through them: any fixed ``s``
and ``D`` give the same function), so the result is differentiable in reverse and forward mode
and works under `jax.jit` and `jax.vmap`.

**Accuracy and range** (float64; relative error in the 1-norm against a 50-digit mpmath
reference, on the simulator's 47 x 47 augmented ``A·dt`` at dt = 1 ms). For a stiff matrix the
squarings cost about ``2^s u`` (u = 1.1e-16): that is the problem's own conditioning (a relative
change u in the entries of A moves its exponential by as much; scipy's errors are the same), so
`MAX_SQUARINGS` = 32 bounds the error at a few 1e-6 and gives NaN beyond, which the simulator
reports as non-finite:

* default design: ``‖A·dt‖₁ = 62``, error 7e-16 (0 squarings);
* ``air_spring.volume`` 1e-8 / 1e-12 / 1e-20 m³: ``‖A·dt‖₁`` = 4e7 / 4e11 / 4e19,
  error 3e-15 / 1e-13 / 5e-9 (2 / 8 / 22 squarings);
* ``air_spring.damping`` 1e8 / 1e12 / 1.8e15 N s/m: 6.5e5 / 6.5e9 / 1.2e13,
  error 2e-13 / 7e-10 / 3e-6 (8 / 21 / 32);
* ``body.wheel_mass`` 1e-5 / 3.4e-10 kg: 5.3e7 / 1.6e12, error 5e-11 / 1e-6 (17 / 32);
* ``tyres.k_front`` 1e13 / 9e27 N/m: 1.7e8 / 1.5e23, error 2e-13 / 1e-5 (8 / 32).

The largest norm handled is therefore not one number: the exponential stays accurate up to
``‖A·dt‖₁ = 4e23`` where the stiffness is oscillatory (a 1e-24 m³ air spring, error 2e-7, 28
squarings) but only to 1.2e13 where it is a huge damping (the hardest case, the cap). Before
either limit the *plant itself* stops being meaningful in float64: below about 1e-16 m³ (air
springs of 6e17 N/m, 1e13 times the suspension) the rounding of ``M⁻¹K`` in
`ambujax.model.state_space` changes the ride (a_w 0.3 % off the rigid limit at 1e-16 m³, 18 % at
1e-18 m³; an unstable plant at 1e-19 m³), whatever the exponential does.

float32 (Padé 7, at most 16 squarings, error about ``2^s · 6e-8``): usable for moderately stiff
designs (a 1e-7 m³ air spring rides 0.7 % off float64); a float32 plant of a stiff design is
itself ill-conditioned (a 1e-10 m³ air spring is unstable in float32), so stiff studies belong
in float64.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from . import _linalg

MAX_SQUARINGS = {"float64": 32, "float32": 16}
"""Most squarings `expm` performs (the length of its squaring scan), per dtype. Each squaring can
double the relative rounding error of the result (for a stiff matrix the error is about
``2^s u``, u the unit roundoff: the problem's own conditioning), so the cap bounds it: about
1e-6 in float64, 4e-3 in float32. Beyond it `expm` returns NaN."""

_PADE13 = (64764752532480000., 32382376266240000., 7771770303897600., 1187353796428800.,
           129060195264000., 10559470521600., 670442572800., 33522128640., 1323241920.,
           40840800., 960960., 16380., 182., 1.)
_PADE7 = (17297280., 8648640., 1995840., 277200., 25200., 1512., 56., 1.)
# Per precision: Padé degree m, θ_m (largest scaled norm within the backward-error bound, from
# Higham 2005, SIAM J. Matrix Anal. Appl. 26(4):1179–1193; the values jax.scipy.linalg.expm
# uses), unit roundoff u.
_SETTINGS = {
    "float64": (13, 5.371920351148152, 2.0 ** -53),
    "float32": (7, 3.925724783138660, 2.0 ** -24),
}
_BALANCE_SWEEPS = 6


def _norm1(x):
    return jnp.max(jnp.sum(jnp.abs(x), axis=-2), axis=-1)


def _dot(a, b):
    return jnp.dot(a, b, precision=jax.lax.Precision.HIGHEST)


def _pow2(k, dtype):
    """``2**k`` for an integer-valued float array `k`, exactly."""
    return jnp.ldexp(jnp.ones((), dtype), k.astype(jnp.int32))


def _balance(a):
    """Exponents ``e`` (integer-valued floats) of a diagonal ``D = 2^e`` such that ``D⁻¹ a D``
    has comparable row and column norms (Parlett–Reinsch, all indices at once; a step is taken
    only where it lowers that index's row + column norm, as LAPACK's gebal does)."""
    n = a.shape[0]
    off = jnp.abs(a) * (1.0 - jnp.eye(n, dtype=a.dtype))

    def sweep(_, e):
        sc = jnp.exp2(e)
        x = off * (1.0 / sc)[:, None] * sc[None, :]
        c = jnp.sum(x, axis=0)
        r = jnp.sum(x, axis=1)
        ok = (c > 0) & (r > 0)
        step = jnp.round(0.5 * jnp.log2(jnp.where(ok, r / jnp.where(ok, c, 1.0), 1.0)))
        f = jnp.exp2(step)
        better = ok & (c * f + r / f < 0.95 * (c + r))
        return e + jnp.where(better, step, 0.0)

    return jax.lax.fori_loop(0, _BALANCE_SWEEPS, sweep, jnp.zeros(n, a.dtype))


def _squarings(b, b_abs, t, powers, m, theta, u):
    """Number of squarings s for ``a = b 2^t`` (Al-Mohy & Higham 2009, Algorithm 5.1 with the
    degree fixed): from the norms of the powers `powers` = {k: b^k}, then ℓ's correction.
    Values only (call it on constants)."""
    def d(k):  # ‖a^k‖^{1/k} / 2^t
        return _norm1(powers[k]) ** (1.0 / k)

    if m == 13:
        eta = jnp.minimum(jnp.maximum(d(6), d(8)), jnp.maximum(d(8), d(10)))
    else:
        eta = jnp.minimum(jnp.maximum(d(4), d(6)), jnp.maximum(d(6), d(8)))
    log_eta = jnp.log2(jnp.where(eta > 0, eta, 1.0)) + t
    s = jnp.where(eta > 0, jnp.maximum(0.0, jnp.ceil(log_eta - math.log2(theta))), 0.0)
    # ℓ(2^-s a, m): α = |c_{2m+1}| ‖ |A_s|^{2m+1} ‖₁ / ‖A_s‖₁, extra = ⌈log2(α/u) / (2m)⌉⁺.
    # ‖ |b|^{2m+1} ‖₁ = max(1ᵀ |b|^{2m+1}): 2m+1 vector products, renormalized (log2 kept).
    n = b.shape[0]

    def step(_, carry):
        v, logv = carry
        v = v @ b_abs
        mx = jnp.max(v)
        mx = jnp.where(mx > 0, mx, 1.0)
        return v / mx, logv + jnp.log2(mx)

    _, log_pow = jax.lax.fori_loop(0, 2 * m + 1, step,
                                   (jnp.ones(n, b.dtype), jnp.zeros((), b.dtype)))
    norm_b = _norm1(b_abs)
    log_c = math.log2(math.factorial(m) ** 2
                      / (math.factorial(2 * m) * math.factorial(2 * m + 1)))
    # log2 α with A_s = b 2^(t - s): the (t - s) factors give 2m+1 - 1 = 2m of them.
    log_alpha = log_c + log_pow - jnp.log2(jnp.where(norm_b > 0, norm_b, 1.0)) + 2 * m * (t - s)
    extra = jnp.maximum(0.0, jnp.ceil((log_alpha - math.log2(u)) / (2 * m)))
    return s + jnp.where(norm_b > 0, extra, 0.0)


def expm(a, *, max_squarings: int | None = None):
    """Matrix exponential of a square float64 or float32 matrix `a` (see the module docstring).

    Differentiable (reverse and forward mode), jit- and vmap-safe. Returns NaN where more than
    `max_squarings` squarings (default `MAX_SQUARINGS` of the dtype) would be needed.
    """
    a = jnp.asarray(a)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"expm: expected a square matrix, got shape {a.shape}.")
    dtype = a.dtype
    if dtype.name not in _SETTINGS:
        raise TypeError(f"expm: dtype {dtype} is not supported; use float64 or float32.")
    m, theta, u = _SETTINGS[dtype.name]
    max_squarings = MAX_SQUARINGS[dtype.name] if max_squarings is None else int(max_squarings)
    n = a.shape[0]
    sg = jax.lax.stop_gradient
    # 1. Balance: D⁻¹ a D with D = 2^e (exact).
    e = _balance(sg(a))
    d = _pow2_vec(e, dtype)
    a = a * (1.0 / d)[:, None] * d[None, :]
    # 2. The number of squarings, from the powers of b = a 2^-t with ‖b‖₁ ≤ 1 (exact scaling:
    # no overflow in the powers). Values only: no derivative flows through s.
    a_c = sg(a)
    nrm = _norm1(a_c)
    _, t = jnp.frexp(jnp.where(nrm > 0, nrm, 1.0))
    t = t.astype(dtype)
    b = a_c * _pow2(-t, dtype)
    p2 = _dot(b, b)
    p4 = _dot(p2, p2)
    p6 = _dot(p4, p2)
    powers = {4: p4, 6: p6, 8: _dot(p4, p4)}
    if m == 13:
        powers[10] = _dot(p4, p6)
    s = _squarings(b, jnp.abs(b), t, powers, m, theta, u)
    # 3. Padé approximant of A_s = a 2^-s (its powers formed afresh: those of b may lose digits
    # to underflow when ‖a‖₁ ≫ η).
    a1 = a * _pow2(-s, dtype)
    a2 = _dot(a1, a1)
    a4 = _dot(a2, a2)
    a6 = _dot(a4, a2)
    eye = jnp.eye(n, dtype=dtype)
    if m == 13:
        c = _PADE13
        uu = _dot(a1, _dot(a6, c[13] * a6 + c[11] * a4 + c[9] * a2)
                  + c[7] * a6 + c[5] * a4 + c[3] * a2 + c[1] * eye)
        vv = (_dot(a6, c[12] * a6 + c[10] * a4 + c[8] * a2)
              + c[6] * a6 + c[4] * a4 + c[2] * a2 + c[0] * eye)
    else:
        c = _PADE7
        uu = _dot(a1, c[7] * a6 + c[5] * a4 + c[3] * a2 + c[1] * eye)
        vv = c[6] * a6 + c[4] * a4 + c[2] * a2 + c[0] * eye
    r = _linalg.solve(vv - uu, vv + uu)

    # 4. s squarings.
    def square(x, i):
        return jax.lax.cond(i < s, lambda y: _dot(y, y), lambda y: y, x), None

    r, _ = jax.lax.scan(square, r, jnp.arange(max_squarings, dtype=dtype))
    r = jnp.where(s > max_squarings, jnp.nan, r)
    # Undo the balancing: D e^{D⁻¹ a D} D⁻¹.
    return r * d[:, None] * (1.0 / d)[None, :]


def _pow2_vec(e, dtype):
    return jnp.ldexp(jnp.ones(e.shape, dtype), e.astype(jnp.int32))


def c2d(a, b_zoh, b_foh, dt):
    """Discretize ``ẋ = A x + B_zoh u + B_foh w(t)`` exactly over one sample interval ``dt``.

    **Arguments:**

    - `a`: `(n, n)` continuous state matrix.
    - `b_zoh`: `(n, m)` input matrix of the zero-order-hold inputs (`m` may be 0).
    - `b_foh`: `(n, p)` input matrix of the first-order-hold inputs (`p` may be 0).
    - `dt`: sample interval (s).

    **Returns:** `(phi, g_u, g_0, g_1)` such that
    `x[k+1] = phi x[k] + g_u u[k] + g_0 w[k] + g_1 w[k+1]`, exact when `u` is constant and `w`
    is linear on `[t_k, t_{k+1}]`. All four come from one `expm` of the augmented matrix
    ``[[A, B_zoh, B_foh, 0], [0, 0, 0, 0], [0, 0, 0, I], [0, 0, 0, 0]] · dt``.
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
