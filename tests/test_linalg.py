"""The LAPACK-free small solvers of `ambujax._linalg` against numpy/scipy (float64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from ambujax import _linalg as L
from ambujax import model as M
from ambujax import params as P


@pytest.mark.parametrize("n", [1, 3, 10, 47])
def test_solve_equals_lapack(n):
    rng = np.random.default_rng(n)
    a = rng.standard_normal((n, n))
    b = rng.standard_normal((n, 3))
    want = np.linalg.solve(a, b)
    np.testing.assert_allclose(np.asarray(L.solve(a, b)), want, rtol=0,
                               atol=1e-12 * np.max(np.abs(want)))
    np.testing.assert_allclose(np.asarray(L.solve(a, b[:, 0])), want[:, 0], rtol=0,
                               atol=1e-12 * np.max(np.abs(want)))


def test_solve_pivots():
    # A zero leading entry: elimination without row exchanges would divide by zero.
    a = np.array([[0.0, 2.0, 1.0], [1.0, 1.0, 0.0], [3.0, 0.0, 1.0]])
    b = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(np.asarray(L.solve(a, b)), np.linalg.solve(a, b), rtol=1e-14)


def test_solve_derivatives_equal_finite_differences_and_vmap():
    rng = np.random.default_rng(0)
    a = jnp.asarray(rng.standard_normal((5, 5)) + 5 * np.eye(5))
    b = jnp.asarray(rng.standard_normal(5))

    def f(a, b):
        return jnp.sum(jnp.sin(L.solve(a, b)))

    ga, gb = jax.grad(f, (0, 1))(a, b)
    h = 1e-6
    for idx in [(0, 0), (2, 4), (4, 1)]:
        e = jnp.zeros_like(a).at[idx].set(h)
        fd = (f(a + e, b) - f(a - e, b)) / (2 * h)
        assert float(ga[idx]) == pytest.approx(float(fd), rel=1e-7, abs=1e-10)
    e = jnp.zeros_like(b).at[3].set(h)
    assert float(gb[3]) == pytest.approx(float((f(a, b + e) - f(a, b - e)) / (2 * h)), rel=1e-7)
    # Forward mode and second order agree with reverse mode and with jnp.linalg.solve's.
    tangent = jnp.asarray(rng.standard_normal((5, 5)))
    _, jv = jax.jvp(lambda a: f(a, b), (a,), (tangent,))
    assert float(jv) == pytest.approx(float(jnp.sum(ga * tangent)), rel=1e-12)
    hess = jax.hessian(f)(a, b)
    want = jax.hessian(lambda a, b: jnp.sum(jnp.sin(jnp.linalg.solve(a, b))))(a, b)
    np.testing.assert_allclose(np.asarray(hess), np.asarray(want), atol=1e-12)
    batch = jnp.stack([a, 2 * a, a.T])
    xs = jax.vmap(L.solve, (0, None))(batch, b)
    want = np.linalg.solve(np.asarray(batch), np.asarray(b)[None, :, None])[..., 0]
    np.testing.assert_allclose(np.asarray(xs), want, rtol=1e-12)


def test_no_lapack_in_the_compiled_solvers():
    # The point of these solvers: a vmapped program that uses them calls no LAPACK kernel.
    rng = np.random.default_rng(1)
    a = jnp.asarray(rng.standard_normal((8, 6, 6)))
    spd = a @ jnp.swapaxes(a, 1, 2) + 6 * jnp.eye(6)[None]

    def both(a, m):
        return L.solve(a, m[0]), L.largest_generalized_eigenvalue(m, a @ a.T)

    def lapack_calls(fn, *args):
        text = jax.jit(jax.vmap(fn)).lower(*args).compile().as_text()
        return text.count('custom_call_target="lapack')

    assert lapack_calls(both, a, spd) == 0
    assert lapack_calls(jnp.linalg.solve, a, spd) > 0


@pytest.mark.parametrize("config", ["isolated", "nonisolated"])
def test_largest_generalized_eigenvalue_is_scipys(config):
    model = M.build_model(P.Params(), config)
    m, k = np.asarray(model.mass), np.asarray(model.stiffness)
    want = scipy.linalg.eigh(k, m, eigvals_only=True).max()
    got = float(L.largest_generalized_eigenvalue(model.mass, model.stiffness))
    assert got == pytest.approx(want, rel=1e-12)
    # Two equal largest eigenvalues, and a pencil whose eigenvalues are all below 0 (the
    # bisection then ends at 2^-80 of its bound, ‖m⁻¹k‖∞ = 1: "about 0", as documented).
    assert float(L.largest_generalized_eigenvalue(np.eye(3), np.diag([2.0, 5.0, 5.0]))) == \
        pytest.approx(5.0, rel=1e-13)
    assert float(L.largest_generalized_eigenvalue(np.eye(2), -np.eye(2))) == \
        pytest.approx(0.0, abs=1e-20)
