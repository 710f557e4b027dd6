"""The matrix exponential behind the exact discretization (`ambujax._lti`) on stiff designs.

The matrices are the real ones: the plant of `ambujax.model.build_model` / `state_space` for
legal but stiff parameter sets (a huge AVI damping, a tiny air-spring volume, very light wheels,
very stiff tyres), augmented as `c2d` and the simulator augment them. Until `_lti.expm`
replaced `jax.scipy.linalg.expm` (at most 16 squarings, counted from ‖A‖₁), every one of them
came back NaN. The references are scipy's `expm` (Al-Mohy & Higham 2009), computed
independently in numpy; its own error on these matrices, against a 50-digit mpmath reference
(checked once by hand, not here: mpmath is not a dependency), is below 2e-10, ours below 6e-11.

Tolerance 1e-8 (relative, 1-norm). For a stiff matrix both algorithms lose about ``2^s u`` to
rounding in the squarings (u = 1.1e-16, s ≤ 17 squarings here: 1.5e-11, times a modest factor),
which is the problem's own conditioning (a relative change of u in the entries of A·dt moves
exp(A·dt) by as much); ours and scipy's differ by at most 6e-10 here (g_0 = g_w − g_1 of the
1e-5 kg wheel: a difference of two blocks). 1e-8 leaves room for another BLAS's rounding and is
far below the NaN that `jax.scipy.linalg.expm` returns for every one of these matrices.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl

from ambujax import _lti
from ambujax import model as M
from ambujax import params as P
from ambujax import simulation as S

DT = 1e-3

# name -> (field, value): stiff but stable legal designs. ‖A·dt‖₁ of the simulator's 47 x 47
# augmented matrix (plant + Wk/Wj filters + held inputs) at dt = 1 ms, and the squarings s:
STIFF = {
    "avi_damping": (lambda q: q.air_spring.damping, 1e10),  # 6.5e7, s = 15
    "air_volume": (lambda q: q.air_spring.volume, 1e-8),  # 4.1e7, s = 2
    "wheel_mass": (lambda q: q.body.wheel_mass, 1e-5),  # 5.3e7, s = 17
    "tyre_stiffness": (lambda q: q.tyres.k_front, 1e13),  # 1.7e8, s = 8
}


def _params(name, value=None):
    field, v = STIFF[name]
    return eqx.tree_at(field, P.Params(), jnp.asarray(v if value is None else value, float))


def _rel(x, ref):
    """‖x − ref‖₁ / ‖ref‖₁ (matrix 1-norm)."""
    x, ref = np.asarray(x, float), np.asarray(ref, float)
    return np.abs(x - ref).sum(0).max() / np.abs(ref).sum(0).max()


def _plant(p):
    ss = M.state_space(M.build_model(p))
    return tuple(np.asarray(m) for m in (ss.a, ss.b_u, ss.b_r))


def _augmented(a, b_u, b_r, dt):
    """``[[A, B_u, B_r, 0], [0, 0, 0, 0], [0, 0, 0, I], [0, 0, 0, 0]] dt``, written here."""
    n, m, p = a.shape[0], b_u.shape[1], b_r.shape[1]
    big = np.zeros((n + m + 2 * p,) * 2)
    big[:n, :n], big[:n, n:n + m], big[:n, n + m:n + m + p] = a, b_u, b_r
    big[n + m:n + m + p, n + m + p:] = np.eye(p)
    return big * dt


def _simulator_matrix(p):
    """The 47 x 47 matrix whose exponential the simulator takes (`simulation._segment`)."""
    model = M.build_model(p)
    ss = M.state_space(model)
    pel = M.acceleration_output(model, model.patient_rows[:1])
    head = M.acceleration_output(model, model.patient_rows[1:])
    a, b_u, b_r, _, _ = S._augmented_system(model, ss, pel, head, jnp.float64)
    a, b_u, b_r = (np.asarray(x) for x in (a, b_u, b_r))
    b_u = np.concatenate([b_u, np.zeros((a.shape[0], 1))], axis=1)  # the constant-force input
    return _augmented(a, b_u, b_r, DT)


@pytest.mark.parametrize("name", sorted(STIFF))
def test_c2d_of_stiff_plants_matches_scipy(name):
    a, b_u, b_r = _plant(_params(name))
    phi, g_u, g_0, g_1 = (np.asarray(x) for x in _lti.c2d(jnp.asarray(a), jnp.asarray(b_u),
                                                           jnp.asarray(b_r), jnp.asarray(DT)))
    e = sl.expm(_augmented(a, b_u, b_r, DT))
    n, m, p = a.shape[0], b_u.shape[1], b_r.shape[1]
    g_s = e[:n, n + m + p:] / DT
    ref = {"phi": e[:n, :n], "g_u": e[:n, n:n + m], "g_0": e[:n, n + m:n + m + p] - g_s,
           "g_1": g_s}
    for key, got in zip(("phi", "g_u", "g_0", "g_1"), (phi, g_u, g_0, g_1)):
        assert np.all(np.isfinite(got)), key
        assert _rel(got, ref[key]) <= 1e-8, (key, _rel(got, ref[key]))


@pytest.mark.parametrize("name", sorted(STIFF))
def test_expm_of_the_simulators_stiff_matrix_matches_scipy(name):
    x = _simulator_matrix(_params(name))
    assert np.abs(x).sum(0).max() > 5.4 * 2 ** 17  # beyond jax.scipy.linalg.expm's reach
    got = np.asarray(jax.jit(_lti.expm)(jnp.asarray(x)))
    assert _rel(got, sl.expm(x)) <= 1e-8


def test_largest_norms_within_the_squaring_cap():
    """A 1e-20 m³ air spring: ‖A·dt‖₁ = 4.1e19, yet only 22 squarings after balancing and the
    norms of powers; ours 2.2e-9 from scipy (both within 5e-9 of the 50-digit reference).
    An AVI damping of 1e18 N s/m needs 41 squarings (> `MAX_SQUARINGS`): NaN, not garbage."""
    x = _simulator_matrix(_params("air_volume", 1e-20))
    assert np.abs(x).sum(0).max() > 1e19
    assert _rel(np.asarray(_lti.expm(jnp.asarray(x))), sl.expm(x)) <= 1e-7
    x = _simulator_matrix(_params("avi_damping", 1e18))
    assert np.all(np.isnan(np.asarray(_lti.expm(jnp.asarray(x)))))


def test_expm_small_and_trivial_matrices():
    rng = np.random.default_rng(0)
    for scale in (0.0, 1e-3, 0.5, 3.0, 40.0):
        x = rng.normal(size=(6, 6)) * scale
        np.testing.assert_allclose(np.asarray(_lti.expm(jnp.asarray(x))), sl.expm(x),
                                   rtol=1e-12, atol=1e-13 * np.abs(sl.expm(x)).max())
    nil = np.triu(rng.normal(size=(5, 5)), 1)  # nilpotent: η = 0, no squaring
    np.testing.assert_allclose(np.asarray(_lti.expm(jnp.asarray(nil))), sl.expm(nil),
                               rtol=1e-13, atol=1e-13)


def test_expm_float32():
    """float32: Padé degree 7; error about 2^s · 6e-8 against the exact exponential of the
    float32 matrix (the float64 scipy result of it)."""
    for name, value, tol in (("air_volume", 1e-8, 2e-5), ("avi_damping", 1e8, 5e-4)):
        x = _simulator_matrix(_params(name, value)).astype(np.float32)
        got = jax.jit(_lti.expm)(jnp.asarray(x))
        assert got.dtype == jnp.float32
        assert _rel(np.asarray(got, float), sl.expm(x.astype(float))) <= tol, name


def test_expm_vmap_jit_and_derivatives_on_a_stiff_matrix():
    """vmap over a default and a stiff matrix equals the single calls; reverse and forward
    derivatives equal the exact Fréchet derivative L(A, E), the upper-right block of
    exp([[A, E], [0, A]]) (scipy), whose adjoint is L(Aᵀ, ·)."""
    xs = np.stack([_simulator_matrix(P.Params()), _simulator_matrix(_params("wheel_mass"))])
    batched = np.asarray(jax.jit(jax.vmap(_lti.expm))(jnp.asarray(xs)))
    # Batched products round differently; the stiff matrix's 17 squarings amplify that (2^s u).
    for i, tol in ((0, 1e-14), (1, 1e-8)):
        assert _rel(batched[i], np.asarray(_lti.expm(jnp.asarray(xs[i])))) <= tol
    x = xs[1]
    n = x.shape[0]
    rng = np.random.default_rng(1)
    g = rng.normal(size=(n, n))  # cotangent
    e = rng.normal(size=(n, n)) * np.abs(x).max()  # tangent, on the scale of A

    def frechet(a, d):
        k = 1.0 / np.abs(d).sum(0).max()  # L is linear in d: scale d to norm 1 for scipy
        big = np.block([[a, k * d], [np.zeros_like(a), a]])
        return sl.expm(big)[:n, n:] / k

    _, vjp = jax.vjp(_lti.expm, jnp.asarray(x))
    (grad,) = vjp(jnp.asarray(g))
    assert _rel(grad, frechet(x.T, g)) <= 1e-8
    _, tangent = jax.jvp(_lti.expm, (jnp.asarray(x),), (jnp.asarray(e),))
    assert _rel(tangent, frechet(x, e)) <= 1e-8
