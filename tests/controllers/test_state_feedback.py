"""Differentiable Lyapunov / Riccati solvers and the state-feedback controllers (pole placement,
LQR) on the compartment design model, checked against scipy and in closed-loop simulation."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl

import ambujax
from ambujax import _linalg as L
from ambujax.controllers.design_model import design_model
from ambujax.controllers.state_feedback import LQR, PolePlacement

SPEED = 20 / 3.6  # m/s
DURATION = 3.0  # s: both axles over the hump (the rear leaves it at 1.63 s) and the settling
TWO_PI = 2 * np.pi


def _stable_matrix(rng, n):
    a = rng.normal(size=(n, n))
    return a - (np.max(np.linalg.eigvals(a).real) + 0.5) * np.eye(n)


def _design_ab(params=None):
    a, b, _ = design_model(ambujax.Params() if params is None else params).state_space()
    return np.asarray(a), np.asarray(b)


# ----------------------------------------------------------------------------------------------
# Lyapunov


@pytest.mark.parametrize("n", [2, 6, 12])
def test_lyapunov_residual_and_scipy(n):
    rng = np.random.default_rng(n)
    a = _stable_matrix(rng, n)
    g = rng.normal(size=(n, n))
    q = g @ g.T
    x = np.asarray(L.solve_continuous_lyapunov(a, q))
    res = a @ x + x @ a.T + q
    assert np.max(np.abs(res)) <= 1e-10 * np.max(np.abs(q))
    # scipy solves a X + X aᴴ = q: our convention has the opposite sign of q.
    np.testing.assert_allclose(x, sl.solve_continuous_lyapunov(a, -q), rtol=1e-10,
                               atol=1e-12 * np.max(np.abs(x)))
    # A nonsymmetric right-hand side is solved as given.
    q2 = rng.normal(size=(n, n))
    x2 = np.asarray(L.solve_continuous_lyapunov(a, q2))
    assert np.max(np.abs(a @ x2 + x2 @ a.T + q2)) <= 1e-10 * np.max(np.abs(q2))


def test_lyapunov_p_is_the_mrac_form():
    a_r, _ = _design_ab()
    q = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    p = np.asarray(L.lyapunov_p(a_r, q))
    assert np.max(np.abs(a_r.T @ p + p @ a_r + q)) <= 1e-10 * np.max(np.abs(p))
    np.testing.assert_allclose(p, sl.solve_continuous_lyapunov(a_r.T, -q), rtol=1e-8,
                               atol=1e-10 * np.max(np.abs(p)))
    assert np.min(np.linalg.eigvalsh(0.5 * (p + p.T))) > 0


def test_lyapunov_jit_vmap_grad():
    rng = np.random.default_rng(3)
    a = jnp.asarray(np.stack([_stable_matrix(rng, 4) for _ in range(3)]))
    q = jnp.asarray(np.stack([np.eye(4) * (i + 1) for i in range(3)]))
    batched = jax.jit(jax.vmap(L.solve_continuous_lyapunov))(a, q)
    for i in range(3):
        np.testing.assert_allclose(batched[i], L.solve_continuous_lyapunov(a[i], q[i]),
                                   rtol=1e-12)
    # d/da of trace(X) against central differences.
    f = lambda a0: jnp.trace(L.solve_continuous_lyapunov(a0, q[0]))  # noqa: E731
    g = jax.grad(f)(a[0])
    h = 1e-6
    e = jnp.zeros((4, 4)).at[1, 2].set(h)
    fd = (f(a[0] + e) - f(a[0] - e)) / (2 * h)
    assert float(g[1, 2]) == pytest.approx(float(fd), rel=1e-6)


# ----------------------------------------------------------------------------------------------
# Riccati

WEIGHTINGS = [
    (np.diag([1 / 0.05 ** 2] * 3 + [10.0] * 3), np.diag([1e-6] * 3)),
    (np.diag([1e4, 3e3, 2e3, 1.0, 0.5, 0.2]), np.diag([1e-7, 1e-6, 3e-6])),
    (np.diag([1.0, 1.0, 1.0, 1e3, 1e3, 1e3]), np.diag([1e-5] * 3)),
]


@pytest.mark.parametrize("load", ["nominal", "table5"])
@pytest.mark.parametrize("qr", range(len(WEIGHTINGS)))
def test_care_matches_scipy_and_stabilizes(load, qr):
    a, b = _design_ab(ambujax.load_case(load))
    q, r = WEIGHTINGS[qr]
    x = np.asarray(L.solve_continuous_are(a, b, q, r))
    xs = sl.solve_continuous_are(a, b, q, r)
    assert np.max(np.abs(x - xs)) <= 1e-6 * np.max(np.abs(xs))
    k = np.linalg.solve(r, b.T @ x)
    res = a.T @ x + x @ a - x @ b @ k + q
    assert np.max(np.abs(res)) <= 1e-8 * np.max(np.abs(q))
    assert np.max(np.linalg.eigvals(a - b @ k).real) < 0
    np.testing.assert_allclose(x, x.T, rtol=0, atol=1e-12 * np.max(np.abs(x)))


def test_care_cross_term_and_initial_gain():
    a, b = _design_ab()
    q, r = WEIGHTINGS[0]
    s = np.random.default_rng(0).normal(size=(6, 3)) * 1e-3
    xs = sl.solve_continuous_are(a, b, q, r, s=s)
    # An unstable A needs a stabilizing initial gain; this one doubles the damping of every mode.
    a_unst = a.copy()
    a_unst[3:, 3:] *= -1.0  # negative damping: A unstable
    k0 = np.concatenate([np.zeros((3, 3)), np.linalg.inv(b[3:]) @ (2 * a_unst[3:, 3:])], axis=1)
    assert np.max(np.linalg.eigvals(a_unst).real) > 0
    assert np.max(np.linalg.eigvals(a_unst - b @ k0).real) < 0
    x = np.asarray(L.solve_continuous_are(a, b, q, r, s))
    assert np.max(np.abs(x - xs)) <= 1e-6 * np.max(np.abs(xs))
    xu = np.asarray(L.solve_continuous_are(a_unst, b, q, r, k0=k0))
    xus = sl.solve_continuous_are(a_unst, b, q, r)
    assert np.max(np.abs(xu - xus)) <= 1e-6 * np.max(np.abs(xus))
    # Without it (k0 = 0 and A unstable) the result is NaN, not a wrong answer.
    assert np.all(np.isnan(np.asarray(L.solve_continuous_are(a_unst, b, q, r))))
    k, _ = L.lqr_gain(a, b, q, r, s)
    np.testing.assert_allclose(k, np.linalg.solve(r, b.T @ xs + s.T), rtol=1e-6,
                               atol=1e-9 * np.max(np.abs(k)))


def test_care_jit_vmap():
    a, b = _design_ab()
    q, r = WEIGHTINGS[1]
    scales = jnp.array([0.5, 1.0, 4.0])
    f = jax.jit(jax.vmap(lambda c: L.solve_continuous_are(a, b, c * q, r)))
    xs = f(scales)
    for i, c in enumerate(scales):
        ref = sl.solve_continuous_are(a, b, float(c) * q, r)
        assert np.max(np.abs(np.asarray(xs[i]) - ref)) <= 1e-6 * np.max(np.abs(ref))


def _fd(f, x0, h):
    def central(hh):
        return (f(x0 + hh) - f(x0 - hh)) / (2 * hh)
    return (4 * central(h / 2) - central(h)) / 3


ENTRIES = [("q", (0, 0)), ("q", (4, 4)), ("r", (1, 1)), ("a", (4, 1)), ("a", (3, 3)),
           ("b", (5, 2))]


def test_care_gradient_matches_finite_differences():
    a, b = _design_ab()
    q, r = WEIGHTINGS[1]
    w = np.random.default_rng(7).normal(size=(6, 6))
    base = {"a": a, "b": b, "q": q, "r": r}

    @jax.jit
    def f(values):
        args = {k: jnp.asarray(v) for k, v in base.items()}
        for i, (which, idx) in enumerate(ENTRIES):
            args[which] = args[which].at[idx].set(values[i])
        x = L.solve_continuous_are(args["a"], args["b"], args["q"], args["r"])
        return jnp.sum(w * x) / jnp.max(jnp.abs(x))  # mixes all entries; O(1)

    x0 = jnp.array([base[which][idx] for which, idx in ENTRIES])
    g = np.asarray(jax.grad(f)(x0))
    for i, (which, idx) in enumerate(ENTRIES):
        e = np.zeros(len(ENTRIES))
        e[i] = 1.0
        fd = _fd(lambda v: float(f(x0 + v * e)), 0.0, 1e-3 * abs(float(x0[i])))
        assert g[i] == pytest.approx(fd, rel=1e-6, abs=1e-12), (which, idx, g[i], fd)
    # Forward mode (the custom JVP itself) agrees with reverse mode.
    direction = np.random.default_rng(8).normal(size=len(ENTRIES)) * np.abs(np.asarray(x0))
    _, t = jax.jvp(f, (x0,), (jnp.asarray(direction),))
    assert float(t) == pytest.approx(float(g @ direction), rel=1e-10)


# ----------------------------------------------------------------------------------------------
# Pole placement


@pytest.mark.parametrize("load", ["nominal", "table5"])
def test_pole_placement_places_the_poles(load):
    params = ambujax.load_case(load)
    omega = np.array([TWO_PI * 0.8, TWO_PI * 2.0, TWO_PI * 1.3])
    zeta = np.array([0.7, 1.0, 2.0])  # underdamped, critical (double pole), overdamped
    c = PolePlacement.from_params(params, omega, zeta)
    a, b = _design_ab(params)
    eig = np.linalg.eigvals(a - b @ np.asarray(c.gain()))
    want = np.concatenate([np.roots([1.0, 2 * z * w, w ** 2]) for w, z in zip(omega, zeta)])
    # Match each requested pole to the nearest closed-loop eigenvalue (a double pole at ζ = 1
    # splits by ~sqrt(eps); hence the looser bound relative to the pole's size).
    for p in want:
        assert np.min(np.abs(eig - p)) <= 1e-6 * abs(p) + 2e-7 * np.max(np.abs(want)), (p, eig)
    # The closed-loop matrix is the decoupled target.
    target = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.diag(omega ** 2),
                                                       -np.diag(2 * zeta * omega)]])
    np.testing.assert_allclose(np.asarray(c.closed_loop()), target, atol=1e-9)


def test_pole_placement_from_poles():
    d = design_model(ambujax.table5())
    poles = np.array([[-2 + 5j, -2 - 5j], [-3.0, -30.0], [-8 - 1j, -8 + 1j]])
    c = PolePlacement.from_poles(d, poles)
    a, b, _ = d.state_space()
    eig = np.sort_complex(np.linalg.eigvals(np.asarray(a - b @ c.gain())))
    np.testing.assert_allclose(eig, np.sort_complex(poles.ravel()), rtol=1e-8)


# ----------------------------------------------------------------------------------------------
# LQR


def test_lqr_gain_equals_scipy():
    d = design_model(ambujax.Params())
    q_s, q_v, r_f = np.array([2e4, 1e4, 5e3]), np.array([30.0, 10.0, 3.0]), np.array(
        [1e-6, 3e-7, 2e-6])
    c = LQR(d, q_s, q_v, r_f)
    a, b = _design_ab()
    q, r = np.diag(np.concatenate([q_s, q_v])), np.diag(r_f)
    xs = sl.solve_continuous_are(a, b, q, r)
    k = np.asarray(c.gain())
    np.testing.assert_allclose(k, np.linalg.solve(r, b.T @ xs), rtol=1e-6,
                               atol=1e-9 * np.max(np.abs(k)))
    np.testing.assert_allclose(c.riccati(), xs, rtol=1e-6, atol=1e-9 * np.max(np.abs(xs)))
    np.testing.assert_allclose(c.init(1e-3), k, rtol=1e-12)


def test_lqr_acceleration_weight_equals_scipy_cross_term():
    d = design_model(ambujax.Params())
    w_a = np.array([0.1, 0.05, 0.2])
    c = LQR(d, np.full(3, 1e4), np.full(3, 10.0), np.full(3, 1e-6), w_a)
    a, b = _design_ab()
    m, kk, cc = (np.asarray(v) for v in (d.mass, d.stiffness, d.damping))
    # acceleration = M⁻¹(−K p − C v + τ) = F x + G τ
    f_x = np.linalg.solve(m, np.concatenate([-kk, -cc], axis=1))
    g_u = np.linalg.inv(m)
    q = np.diag(np.concatenate([np.full(3, 1e4), np.full(3, 10.0)])) + f_x.T @ np.diag(w_a) @ f_x
    s = f_x.T @ np.diag(w_a) @ g_u
    r = np.diag(np.full(3, 1e-6)) + g_u.T @ np.diag(w_a) @ g_u
    xs = sl.solve_continuous_are(a, b, q, r, s=s)
    k = np.asarray(c.gain())
    np.testing.assert_allclose(k, np.linalg.solve(r, b.T @ xs + s.T), rtol=1e-6,
                               atol=1e-9 * np.max(np.abs(k)))


def test_lqr_scales_are_brysons_rule_per_mount():
    d = design_model(ambujax.table5())
    c = LQR.from_scales(d, stroke_scale=0.02, velocity_scale=0.1, force_scale=500.0,
                        acceleration_scale=2.0)
    rng = np.random.default_rng(1)
    p, tau = rng.normal(size=3), rng.normal(size=3)
    s, alloc = np.asarray(d.s), np.asarray(d.alloc)

    def quad(w, z):
        w = np.asarray(w)
        return z @ (np.diag(w) if w.ndim == 1 else w) @ z

    assert quad(c.q_stroke, p) == pytest.approx(np.sum((s @ p / 0.02) ** 2), rel=1e-12)
    assert quad(c.q_velocity, p) == pytest.approx(np.sum((s @ p / 0.1) ** 2), rel=1e-12)
    assert quad(c.q_acceleration, p) == pytest.approx(np.sum((s @ p / 2.0) ** 2), rel=1e-12)
    assert quad(c.r_force, tau) == pytest.approx(np.sum((alloc @ tau / 500.0) ** 2), rel=1e-12)


def test_step_is_feedback_of_the_measured_design_state():
    d = design_model(ambujax.Params())
    c = PolePlacement(d, TWO_PI * 1.0, 0.7)
    rng = np.random.default_rng(2)
    meas = ambujax.sensors.Measurement(*(jnp.asarray(rng.normal(size=4)) for _ in range(6)))
    k = c.init(1e-3)
    u, state = c.step(k, meas, 1e-3)
    s_pinv = np.linalg.pinv(np.asarray(d.s))
    x = np.concatenate([s_pinv @ np.asarray(meas.stroke), s_pinv @ np.asarray(meas.comp_velocity)])
    tau = -np.asarray(k) @ x
    np.testing.assert_allclose(u, np.asarray(d.s) @ np.linalg.solve(d.s.T @ d.s, tau), rtol=1e-10)
    np.testing.assert_allclose(np.asarray(d.s).T @ np.asarray(u), tau, rtol=1e-10)  # τ = Sᵀu
    assert state is k


# ----------------------------------------------------------------------------------------------
# Closed loop


@pytest.fixture(scope="module")
def nonisolated_aw():
    tr = ambujax.simulate(ambujax.Params(), ambujax.WattHump(start=1.0), config="nonisolated",
                          speed=SPEED, duration=DURATION)
    return float(ambujax.ride_metrics(tr)["a_w"])


def _run(controller, params=None):
    tr = ambujax.simulate(ambujax.Params() if params is None else params,
                          ambujax.WattHump(start=1.0), controller, speed=SPEED,
                          duration=DURATION)
    return tr, ambujax.ride_metrics(tr)


@pytest.mark.parametrize("make,factor,stroke_ok", [
    # Defaults: stroke inside the ±75 mm AVI travel; a_w at most 0.6 / 0.7 x non-isolated.
    (lambda p: PolePlacement.from_params(p), 0.6, True),
    (lambda p: LQR.from_params(p), 0.7, True),
    # Soft designs isolate far better (a_w at most 0.15 / 0.1 x non-isolated) but need more
    # stroke than the AVI has: state feedback alone cannot have both on this hump.
    (lambda p: PolePlacement.from_params(p, TWO_PI * 0.5, 1.0), 0.15, False),
    (lambda p: LQR.from_params(p, 0.05, 0.02, 1000.0), 0.1, False),
])
@pytest.mark.parametrize("load", ["nominal", "table5"])
def test_closed_loop_on_watt_hump(nonisolated_aw, make, factor, stroke_ok, load):
    c = make(ambujax.Params())  # designed for the nominal load; the vehicle may carry another
    tr, m = _run(c, ambujax.load_case(load))
    assert int(tr.status) == 0
    assert float(m["a_w"]) <= factor * nonisolated_aw, (float(m["a_w"]), nonisolated_aw)
    assert (float(m["max_stroke"]) <= 0.075) == stroke_ok, float(m["max_stroke"])
    assert float(m["max_force"]) < 1488.0
    # The gain is constant and recorded as the controller state.
    np.testing.assert_allclose(tr.controller_state[-1], c.gain(), rtol=1e-12)


def _loads():
    return jnp.array([0.0, 78.0, 150.0]), jnp.array([0.0, 1.2, -0.4]), jnp.array([0.0, -0.5, 0.3])


@pytest.mark.slow  # by default, controllers/test_registry.py runs pole placement
# under jit(vmap(value_and_grad)); this adds vmap against a loop over loads
def test_pole_placement_vmap_over_gains_and_loads_equals_loop():
    base = ambujax.Params()
    heave = jnp.array([0.6, 1.0, 2.0]) * TWO_PI

    def run(w, m, dx, dy):
        c = PolePlacement.from_params(base, jnp.stack([w, TWO_PI * 3.0, TWO_PI * 3.0]),
                                      jnp.array([1.0, 0.5, 0.5]))
        tr, met = _run(c, ambujax.with_payload(base, m, dx, dy))
        return met["a_w"], met["max_stroke"], tr.status

    batched = jax.jit(jax.vmap(run))(heave, *_loads())
    for i in range(3):
        one = run(heave[i], *(v[i] for v in _loads()))
        assert int(batched[2][i]) == int(one[2]) == 0
        np.testing.assert_allclose(batched[0][i], one[0], rtol=1e-10)
        np.testing.assert_allclose(batched[1][i], one[1], rtol=1e-10)
    assert len({round(float(v), 6) for v in batched[0]}) == 3  # the elements differ


@pytest.mark.slow  # by default, controllers/test_registry.py runs the LQR under
# jit(vmap(value_and_grad)) over its design space; this adds vmap against a loop over loads
def test_lqr_vmap_over_weights_and_loads_equals_loop():
    base = ambujax.Params()
    stroke_scale = jnp.array([0.005, 0.01, 0.03])

    def run(s, m, dx, dy):
        tr, met = _run(LQR.from_params(base, s), ambujax.with_payload(base, m, dx, dy))
        return met["a_w"], met["max_stroke"], tr.status

    batched = jax.vmap(run)(stroke_scale, *_loads())
    for i in range(3):
        one = run(stroke_scale[i], *(v[i] for v in _loads()))
        assert int(batched[2][i]) == int(one[2]) == 0
        np.testing.assert_allclose(batched[0][i], one[0], rtol=1e-10)
        np.testing.assert_allclose(batched[1][i], one[1], rtol=1e-10)


def _grad_check(f, x0):
    """`jax.grad` of the simulated metric `f` against Richardson-extrapolated central
    differences with a 1 % step per component (the metric's ~1e-13 round-off would swamp a tiny
    step)."""
    x0 = jnp.asarray(x0)
    g = np.asarray(jax.grad(f)(x0))
    for i in range(x0.shape[0]):
        e = np.zeros(x0.shape[0])
        e[i] = 1.0
        fd = _fd(lambda v: float(f(x0 + v * e)), 0.0, 1e-2 * abs(float(x0[i])))
        assert g[i] == pytest.approx(fd, rel=1e-5), (i, g[i], fd)
        assert g[i] != 0.0


@pytest.mark.slow  # by default covered by test_registry.py (the pole tunables' gradient)
def test_pole_placement_grad_matches_finite_differences():
    base = ambujax.Params()
    default = PolePlacement.from_params(base)

    def f(v):  # heave ω, heave ζ, pitch ω
        omega = default.omega.at[0].set(v[0]).at[1].set(v[2])
        zeta = default.zeta.at[0].set(v[1])
        return _run(PolePlacement.from_params(base, omega, zeta))[1]["a_w"]

    _grad_check(f, [default.omega[0], default.zeta[0], default.omega[1]])


@pytest.mark.slow  # by default covered by test_registry.py (the LQR tunables' gradient)
def test_lqr_grad_matches_finite_differences():
    base = ambujax.Params()

    def f(v):
        c = LQR.from_params(base, stroke_scale=v[0], force_scale=v[1])
        return _run(c)[1]["a_w"]

    _grad_check(f, [0.01, 1000.0])


# ----------------------------------------------------------------------------------------------
# Bad inputs


def test_bad_pole_placement_inputs():
    d = design_model(ambujax.Params())
    with pytest.raises(ValueError, match=r"PolePlacement omega = \[-1.0, 1.0, 1.0\] rad/s must "
                                         r"be > 0"):
        PolePlacement(d, [-1.0, 1.0, 1.0], 1.0)
    with pytest.raises(ValueError, match=r"PolePlacement zeta = \[0.0, 0.0, 0.0\] must be > 0"):
        PolePlacement(d, 1.0, 0.0)
    with pytest.raises(ValueError, match=r"PolePlacement omega has shape \(2,\)"):
        PolePlacement(d, [1.0, 2.0], 1.0)
    with pytest.raises(ValueError, match=r"PolePlacement zeta = \[nan, 1.0, 1.0\] is not finite"):
        PolePlacement(d, 1.0, [np.nan, 1.0, 1.0])
    with pytest.raises(TypeError, match=r"PolePlacement design must be an ambujax"):
        PolePlacement(ambujax.Params(), 1.0, 1.0)
    with pytest.raises(ValueError, match=r"complex-conjugate pair or two real poles"):
        PolePlacement.from_poles(d, [[-1 + 1j, -1 + 1j], [-1, -2], [-1, -2]])
    with pytest.raises(ValueError, match=r"must all have negative real parts"):
        PolePlacement.from_poles(d, [[1 + 1j, 1 - 1j], [-1, -2], [-1, -2]])
    with pytest.raises(ValueError, match=r"PolePlacement poles have shape \(6,\)"):
        PolePlacement.from_poles(d, np.full(6, -1.0))


def test_bad_lqr_inputs():
    d = design_model(ambujax.Params())
    ok = dict(q_stroke=np.ones(3), q_velocity=np.ones(3), r_force=np.ones(3))

    def make(**kw):
        args = dict(ok)
        args.update(kw)
        return LQR(d, **args)

    with pytest.raises(ValueError, match=r"LQR r_force = \[1.0, 0.0, 1.0\] must be > 0"):
        make(r_force=[1.0, 0.0, 1.0])
    with pytest.raises(ValueError, match=r"LQR q_stroke = \[-1.0, 1.0, 1.0\] must be >= 0"):
        make(q_stroke=[-1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match=r"LQR q_velocity has shape \(6,\)"):
        make(q_velocity=np.ones(6))
    with pytest.raises(ValueError, match=r"LQR r_force must be positive definite"):
        make(r_force=np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
    with pytest.raises(ValueError, match=r"LQR q_acceleration = .* must be a symmetric matrix"):
        make(q_acceleration=np.triu(np.ones((3, 3))))
    with pytest.raises(ValueError, match=r"LQR stroke_scale = -0.01 must be a positive"):
        LQR.from_scales(d, stroke_scale=-0.01)
    with pytest.raises(ValueError, match=r"LQR iterations = 0 must be >= 1"):
        make(iterations=0)


def test_bad_solver_inputs():
    a, b = _design_ab()
    with pytest.raises(ValueError, match=r"solve_continuous_lyapunov: q has shape \(5, 5\)"):
        L.solve_continuous_lyapunov(a, np.eye(5))
    with pytest.raises(ValueError, match=r"solve_continuous_are: b has shape \(5, 3\)"):
        L.solve_continuous_are(a, np.ones((5, 3)), np.eye(6), np.eye(3))
    with pytest.raises(ValueError, match=r"solve_continuous_are: r has shape \(2, 2\)"):
        L.solve_continuous_are(a, b, np.eye(6), np.eye(2))
    with pytest.raises(ValueError, match=r"solve_continuous_are: k0 has shape \(6, 3\)"):
        L.solve_continuous_are(a, b, np.eye(6), np.eye(3), k0=np.zeros((6, 3)))


def test_weights_are_traced_through_without_validation_errors():
    # Inside jit the values are tracers: only shapes are checked, and the gain stays a
    # differentiable function of the weights.
    d = design_model(ambujax.Params())
    k = jax.jit(lambda w: LQR(d, w * jnp.ones(3), jnp.ones(3), jnp.full(3, 1e-6)).gain())(1e4)
    ref = LQR(d, np.full(3, 1e4), np.ones(3), np.full(3, 1e-6)).gain()
    np.testing.assert_allclose(k, ref, rtol=1e-10)
    assert isinstance(eqx.filter(LQR.from_params(ambujax.Params()), eqx.is_array), LQR)
