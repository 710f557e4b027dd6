"""Differentiable linear algebra for controller design (pure JAX, small dense systems).

Solvers, all jit-, vmap- and grad-safe and written for the small dimensions of the vehicle
model and the controller design models (n ≤ ~50):

* `solve` / `inv`: a small dense linear system by Gauss–Jordan elimination with partial
  pivoting, differentiated through `jax.lax.custom_linear_solve`, and
  `largest_generalized_eigenvalue`: the largest λ of ``k v = λ m v``, by bisection on the
  inertia of ``σ m − k`` (a value for checks: not differentiated). Both are element-wise XLA
  operations, no LAPACK call: under `jax.vmap` each is one vectorized loop over the batch, and
  several CPU devices can run them at once. A ride's set-up uses only these.
* `solve_continuous_lyapunov` / `lyapunov_p`: the continuous Lyapunov equation, solved as the
  Kronecker ("vec") linear system of size n² with `solve`. Differentiation goes
  straight through the linear solve.
* `solve_continuous_are`: the stabilizing solution of the continuous algebraic Riccati equation,
  computed by Newton–Kleinman iterations (one Lyapunov solve each) and differentiated
  *implicitly* (`jax.custom_jvp`): the tangent solves one Lyapunov equation of the closed loop, so
  the derivative is exact at the solution and independent of the iterations that found it.

**Lyapunov convention.** ``solve_continuous_lyapunov(a, q)`` returns ``X`` with

    a X + X aᵀ + q = 0

(the form whose solution is the controllability Gramian ``∫ e^{at} q e^{aᵀt} dt`` for a Hurwitz
`a`). This is ``scipy.linalg.solve_continuous_lyapunov(a, -q)``: scipy's right-hand side has
the opposite sign. The form the Lyapunov design of MRAC needs, ``P`` with
``A_rᵀ P + P A_r = −Q``, is `lyapunov_p` ``(a_r, q)`` (= ``solve_continuous_lyapunov(a_r.T, q)``).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp


def _sym(x):
    return 0.5 * (x + jnp.swapaxes(x, -1, -2))


def _check_square(name, x, n=None):
    if x.ndim != 2 or x.shape[0] != x.shape[1] or (n is not None and x.shape[0] != n):
        want = "a square matrix" if n is None else f"shape ({n}, {n})"
        raise ValueError(f"{name} has shape {x.shape}; it must be {want}.")


def solve_continuous_lyapunov(a, q):
    """Solve ``a X + X aᵀ + q = 0`` for ``X``.

    The n² x n² Kronecker system ``(a ⊗ I + I ⊗ a) vec(X) = −vec(q)`` is solved by Gauss–Jordan
    elimination (`solve`), so the result is differentiable in `a` and `q`, and the function can be
    jitted and vmapped (batch with `jax.vmap`; the arguments here are single matrices). The
    solution is unique when no two eigenvalues of `a` sum to zero (e.g. `a` Hurwitz); `q` need not
    be symmetric. Meant for small n (the cost is O(n⁶)).

    Equal to ``scipy.linalg.solve_continuous_lyapunov(a, -q)``.

    **Arguments:**

    - `a`: (n, n) real or complex matrix.
    - `q`: (n, n) right-hand side.

    **Returns:** ``X`` (n, n).
    """
    a = jnp.asarray(a)
    q = jnp.asarray(q)
    _check_square("solve_continuous_lyapunov: a", a)
    _check_square("solve_continuous_lyapunov: q", q, a.shape[0])
    n = a.shape[0]
    dtype = jnp.result_type(a, q)
    eye = jnp.eye(n, dtype=dtype)
    # Row-major vec: vec(a X) = (a ⊗ I) vec(X), vec(X aᵀ) = (I ⊗ a) vec(X).
    op = jnp.kron(a.astype(dtype), eye) + jnp.kron(eye, a.astype(dtype))
    x = solve(op, -q.astype(dtype).reshape(n * n))
    return x.reshape(n, n)


def lyapunov_p(a_r, q):
    """The Lyapunov matrix of a reference model: ``P`` with ``a_rᵀ P + P a_r + q = 0``.

    For a Hurwitz `a_r` and symmetric positive definite `q`, ``P`` is symmetric positive definite
    (the ``P`` of the MRAC adaptation laws ``… eᵀ P B``).

    **Arguments:**

    - `a_r`: (n, n) reference-model matrix (Hurwitz).
    - `q`: (n, n) weight, usually symmetric positive definite.

    **Returns:** ``P`` (n, n).
    """
    return solve_continuous_lyapunov(jnp.swapaxes(jnp.asarray(a_r), -1, -2), q)


def _is_stable(a_cl):
    """True when `a_cl` is Hurwitz: ``a_clᵀ Y + Y a_cl = −I`` has a positive definite solution."""
    n = a_cl.shape[0]
    y = _sym(lyapunov_p(a_cl, jnp.eye(n, dtype=a_cl.dtype)))
    lam = jnp.linalg.eigvalsh(y)
    return jnp.all(jnp.isfinite(y)) & (lam[0] > 0)


def _care_residual(a, b, q, r, x):
    k = solve(r, b.T @ x)
    return a.T @ x + x @ a - x @ b @ k + q


def _care_newton(a, b, q, r, k0, iterations):
    def body(_, k):
        a_k = a - b @ k
        x = _sym(lyapunov_p(a_k, q + k.T @ r @ k))
        return solve(r, b.T @ x)

    k = jax.lax.fori_loop(0, iterations, body, k0)
    a_k = a - b @ k
    return _sym(lyapunov_p(a_k, q + k.T @ r @ k))


@partial(jax.custom_jvp, nondiff_argnums=(5,))
def _care(a, b, q, r, k0, iterations):
    x = _care_newton(a, b, q, r, k0, iterations)
    # Guard: a gain that never stabilized, or iterations that did not converge, give NaN rather
    # than a plausible-looking wrong answer.
    res = _care_residual(a, b, q, r, x)
    k = solve(r, b.T @ x)
    scale = (2 * jnp.linalg.norm(a.T @ x) + jnp.linalg.norm(x @ b @ k) + jnp.linalg.norm(q)
             + jnp.finfo(x.dtype).tiny)
    converged = jnp.linalg.norm(res) <= jnp.sqrt(jnp.finfo(x.dtype).eps) * scale
    ok = converged & _is_stable(a - b @ k)
    return jnp.where(ok, x, jnp.nan)


@_care.defjvp
def _care_jvp(iterations, primals, tangents):
    a, b, q, r, k0 = primals
    da, db, dq, dr, _ = tangents  # the solution does not depend on the initial gain
    x = _care(a, b, q, r, k0, iterations)
    k = solve(r, b.T @ x)
    a_cl = a - b @ k
    rhs = da.T @ x + x @ da + dq - x @ db @ k - k.T @ db.T @ x + k.T @ dr @ k
    dx = _sym(lyapunov_p(a_cl, _sym(rhs)))
    return x, dx


def solve_continuous_are(a, b, q, r, s=None, *, k0=None, iterations=40):
    """The stabilizing solution ``X`` of the continuous algebraic Riccati equation

        Aᵀ X + X A − (X B + S) R⁻¹ (Bᵀ X + Sᵀ) + Q = 0,

    the LQR of ``ẋ = A x + B u`` with cost ``∫ xᵀQx + 2xᵀS u + uᵀR u dt`` and optimal gain
    ``K = R⁻¹ (Bᵀ X + Sᵀ)`` (``u = −K x``); `s` = None means ``S = 0``. Same equation and argument
    order as ``scipy.linalg.solve_continuous_are(a, b, q, r, s=s)``.

    **Method.** Newton–Kleinman: from a stabilizing gain ``K₀``, each iteration solves the
    Lyapunov equation ``(A − BKᵢ)ᵀ X + X (A − BKᵢ) = −(Q + KᵢᵀRKᵢ)`` and sets
    ``Kᵢ₊₁ = R⁻¹BᵀX``; the iterates stay stabilizing and converge monotonically, quadratically
    near the solution. A fixed number of iterations runs under `jax.lax.fori_loop` (further
    iterations leave a converged solution unchanged). The cross term is removed first by the
    usual substitution ``A − BR⁻¹Sᵀ``, ``Q − SR⁻¹Sᵀ``.

    **Requirements.** ``(A, B)`` stabilizable, ``(A, Q − SR⁻¹Sᵀ)`` detectable, ``R`` symmetric
    positive definite, ``[[Q, S], [Sᵀ, R]]`` positive semidefinite, and `k0` stabilizing:
    ``A − B k0`` Hurwitz. The default ``k0 = 0`` requires ``A`` itself to be Hurwitz. If the
    iterations end non-converged (relative residual above √eps) or with an unstable closed loop,
    the result is NaN everywhere: inside `jit` the failure stays visible instead of a wrong gain.

    **Derivatives** are implicit (`jax.custom_jvp`, so forward and reverse mode): with
    ``K = R⁻¹BᵀX`` and ``A_cl = A − BK``, the tangent solves

        A_clᵀ dX + dX A_cl = −(dAᵀX + X dA + dQ − X dB K − Kᵀ dBᵀ X + Kᵀ dR K),

    one Lyapunov solve at the solution, exact whatever the iteration count. They flow to `a`, `b`,
    `q`, `r` and `s`; the result does not depend on `k0`.

    **Arguments:**

    - `a`: (n, n) state matrix.
    - `b`: (n, m) input matrix.
    - `q`: (n, n) state weight (symmetric positive semidefinite).
    - `r`: (m, m) input weight (symmetric positive definite).
    - `s`: (n, m) cross weight, or None.
    - `k0`: (m, n) stabilizing initial gain for the problem as stated (``u = −k0 x``), or None for
      zero (A Hurwitz).
    - `iterations`: number of Newton–Kleinman iterations (static).

    **Returns:** ``X`` (n, n), symmetric.
    """
    a, b, q, r = (jnp.asarray(v) for v in (a, b, q, r))
    dtype = jnp.result_type(a, b, q, r, float)
    a, b, q, r = (v.astype(dtype) for v in (a, b, q, r))
    _check_square("solve_continuous_are: a", a)
    n = a.shape[0]
    if b.ndim != 2 or b.shape[0] != n:
        raise ValueError(f"solve_continuous_are: b has shape {b.shape}; it must be ({n}, m).")
    m = b.shape[1]
    _check_square("solve_continuous_are: q", q, n)
    _check_square("solve_continuous_are: r", r, m)
    k0 = jnp.zeros((m, n), dtype) if k0 is None else jnp.asarray(k0, dtype)
    if k0.shape != (m, n):
        raise ValueError(f"solve_continuous_are: k0 has shape {k0.shape}; it must be ({m}, {n}).")
    iterations = int(iterations)
    if iterations < 1:
        raise ValueError(f"solve_continuous_are: iterations = {iterations} must be >= 1.")
    q = _sym(q)
    r = _sym(r)
    if s is not None:
        s = jnp.asarray(s, dtype)
        if s.shape != (n, m):
            raise ValueError(f"solve_continuous_are: s has shape {s.shape}; it must be ({n}, {m}).")
        r_inv_st = solve(r, s.T)  # (m, n)
        a = a - b @ r_inv_st
        q = _sym(q - s @ r_inv_st)
        k0 = k0 - r_inv_st  # same closed loop: A − B k0 = (A − B R⁻¹Sᵀ) − B (k0 − R⁻¹Sᵀ)
    return _care(a, b, q, r, k0, iterations)


def lqr_gain(a, b, q, r, s=None, *, k0=None, iterations=40):
    """The LQR gain ``K = R⁻¹ (Bᵀ X + Sᵀ)`` (``u = −K x``) with ``X`` from `solve_continuous_are`
    (same arguments). **Returns:** ``(K (m, n), X (n, n))``."""
    x = solve_continuous_are(a, b, q, r, s, k0=k0, iterations=iterations)
    r = _sym(jnp.asarray(r, x.dtype))
    bt_x = jnp.asarray(b, x.dtype).T @ x
    if s is not None:
        bt_x = bt_x + jnp.asarray(s, x.dtype).T
    return solve(r, bt_x), x


# ----------------------------------------------------------------------------------------------
# Small dense systems without LAPACK


def _gauss_jordan(a, b):
    """``a⁻¹ b`` by Gauss–Jordan elimination with partial pivoting, in element-wise operations
    only (one `jax.lax.fori_loop` over the columns of `a`): `a` (n, n), `b` (n, k).

    The rows are not swapped: column j is eliminated with the largest |entry| among the rows
    not yet used as pivots, that row is scaled and marked, and the solution's rows are read in
    pivot order at the end (one gather). Each step is then one pass over the matrix (a swap
    would add selects on dynamic rows to every element of it, and a copy)."""
    n = a.shape[0]
    m = jnp.concatenate([a, b], axis=1)
    rows = jnp.arange(n)

    def column(j, carry):
        m, used, order = carry
        col = m[:, j]
        p = jnp.argmax(jnp.where(used, -1.0, jnp.abs(col)))
        row_p = m[p] * (1.0 / m[p, j])
        is_p = rows == p
        m = jnp.where(is_p[:, None], row_p[None, :], m - col[:, None] * row_p[None, :])
        return m, used | is_p, order.at[j].set(p.astype(order.dtype))

    start = (m, jnp.zeros(n, bool), jnp.zeros(n, rows.dtype))
    m, _, order = jax.lax.fori_loop(0, n, column, start)
    return m[order, n:]


def solve(a, b):
    """``x`` with ``a x = b`` for a small square `a` (n, n) and `b` (n,) or (n, k).

    The same answer as `jnp.linalg.solve` (Gauss–Jordan elimination with partial pivoting, to
    the rounding of LU), computed in element-wise XLA operations instead of LAPACK calls: under
    `jax.vmap` it is one vectorized loop over the batch, where LAPACK's kernels run once per
    batch element, on the thread of whichever device calls them, through a BLAS whose own
    threads compete with the devices' (several CPU devices running batched LAPACK calls at once
    can stall). Differentiable in both arguments, in forward and reverse mode and to any order
    (`jax.lax.custom_linear_solve`: the derivative solves with `a` or ``aᵀ`` again). O(n³) per
    right-hand-side block: meant for the model's n ≤ ~50."""
    a = jnp.asarray(a)
    b = jnp.asarray(b)
    _check_square("solve: a", a)
    dtype = jnp.result_type(a, b)
    a, b = a.astype(dtype), b.astype(dtype)
    vec = b.ndim == 1
    rhs = b[:, None] if vec else b

    def matvec(x):
        return a @ x

    x = jax.lax.custom_linear_solve(
        matvec, rhs, solve=lambda _, r: _gauss_jordan(a, r),
        transpose_solve=lambda _, r: _gauss_jordan(a.T, r))
    return x[:, 0] if vec else x


def inv(a):
    """The inverse of a small square matrix (`solve` with the identity)."""
    a = jnp.asarray(a)
    return solve(a, jnp.eye(a.shape[0], dtype=a.dtype))


def _count_above(m, k, sigma):
    """How many eigenvalues of the symmetric-definite pencil ``k v = λ m v`` exceed `sigma`:
    the negative pivots of ``σ m − k`` (Sylvester's law of inertia), by symmetric Gaussian
    elimination without pivoting."""
    n = m.shape[0]
    rows = jnp.arange(n)

    def step(j, carry):
        s, count = carry
        d = s[j, j]
        count = count + (d < 0)
        f = jnp.where(rows > j, s[:, j] / d, 0.0)
        return s - f[:, None] * s[j][None, :], count

    return jax.lax.fori_loop(0, n, step, (sigma * m - k, jnp.zeros((), jnp.int32)))[1]


def largest_generalized_eigenvalue(m, k, iterations=80):
    """The largest λ of ``k v = λ m v`` for symmetric `k` and symmetric positive definite `m`
    (small, n ≤ ~50), without LAPACK: bisection on the inertia of ``σ m − k`` (`_count_above`)
    between 0 and a bound of the spectrum (``‖m⁻¹ k‖_∞``; below 0 when no λ is positive, and
    then the bisection returns about 0). `iterations` halvings of that interval: 80 leave the
    interval at the rounding of the inertia count itself (relative 1e-14 or so). Under
    `jax.vmap`, one vectorized loop over the batch. Not differentiable (a value for checks)."""
    m, k = jax.lax.stop_gradient((jnp.asarray(m), jnp.asarray(k)))
    hi = jnp.max(jnp.sum(jnp.abs(solve(m, k)), axis=1)) * (1.0 + 1e-12) + jnp.finfo(m.dtype).tiny

    def bisect(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        above = _count_above(m, k, mid) > 0
        return jnp.where(above, mid, lo), jnp.where(above, hi, mid)

    lo, hi = jax.lax.fori_loop(0, iterations, bisect, (jnp.zeros_like(hi), hi))
    return 0.5 * (lo + hi)
