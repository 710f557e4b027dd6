"""MRAC: Lyapunov decrease, adaptation benefit, projection, load change, transformations."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ambujax as aj
from ambujax.controllers import design_model
from ambujax.controllers.mrac import MRAC, lyapunov_function

NOMINAL = aj.Params()
TABLE5 = aj.table5()
HUMP = aj.WattHump(start=1.0)
TWO_HUMPS = aj.Composite((aj.WattHump(start=1.0), aj.WattHump(start=41.0)))  # 2nd at t ≈ 7.2 s


def _mrac(gamma=1e6, **kw):
    return MRAC.from_params(NOMINAL, gamma_x=gamma, gamma_r=gamma, gamma_theta=gamma, **kw)


def test_ideal_gains_match_the_reference_model():
    """With the true compartment's ideal gains, A + BΛK_xᵀ = A_r (the matching condition)."""
    ctrl = _mrac()
    true = design_model(TABLE5)
    kx, _, _ = ctrl.ideal_gains(true)
    a, b, _ = true.state_space()
    a_r, _, _ = ctrl.reference_matrices()
    np.testing.assert_allclose(a + b @ kx.T, a_r, atol=1e-9)


def test_lyapunov_function_non_increasing_in_the_matched_case():
    """Table 5 plant, nominal initial estimates, no saturation and no noise: V never grows by
    more than the sampled-data discretization allows, and the tracking error dies out."""
    ctrl = _mrac(1e6)
    tr = aj.simulate(TABLE5, HUMP, ctrl, duration=10.0, saturation=False)
    assert int(tr.status) == 0
    v = np.asarray(lyapunov_function(ctrl, tr.controller_state, design_model(TABLE5)))
    dv = np.diff(v)
    # Sampled-data tolerance: a positive increment per step is O(dt²) of V; we allow 1e-6 V(0)
    # (the largest one observed is ~2e-8 V(0)).
    assert dv.max() <= 1e-6 * v[0], dv.max() / v[0]
    assert v[-1] < v[0]  # the estimates really moved towards the truth
    e = np.asarray(tr.controller_state.error)
    p = np.asarray(ctrl.lyapunov_p())
    en = np.sqrt(np.einsum("ti,ij,tj->t", e, p, e))
    assert en[-1000:].max() <= 0.01 * en.max()  # decayed to 1 % of its peak in the last second


def test_adaptation_beats_fixed_gains_on_the_table5_load():
    """The second of two humps: the adapted controller tracks its reference model better than
    the same controller with Γ = 0 (fixed nominal gains) — by a factor of at least 4 in the
    r.m.s. of ‖e‖_P over the second hump (measured: 5.3 with Γ = 3e6; 1.8 with Γ = 1e6, 17 with
    Γ = 1e7)."""
    def err_rms(gamma):
        ctrl = _mrac(gamma)
        tr = aj.simulate(TABLE5, TWO_HUMPS, ctrl, duration=14.0, saturation=False)
        e = tr.controller_state.error[7000:]
        p = ctrl.lyapunov_p()
        return float(jnp.sqrt(jnp.mean(jnp.einsum("ti,ij,tj->t", e, p, e))))

    fixed = err_rms(0.0)
    adapted = err_rms(3e6)
    assert fixed / adapted >= 4.0, fixed / adapted


def test_projection_keeps_estimates_bounded_under_persistent_bias():
    """A stroke-sensor bias of 5 mm and a velocity bias of 2 cm/s look to the adaptive law like a
    tracking error that never goes away; without a bound the estimates would drift without end."""
    noise = aj.SensorNoise(bias=(0.005, 0.0, 0.02, 0.0, 0.0, 0.0))
    ctrl = _mrac(1e8)
    tr = aj.simulate(TABLE5, HUMP, ctrl, duration=10.0, noise=noise, saturation=False)
    st = tr.controller_state
    kx0, kr0, th0 = ctrl.ideal_gains(ctrl.design)
    dev_x = np.abs(np.asarray(st.k_x) - np.asarray(kx0)[None])
    dev_t = np.abs(np.asarray(st.theta) - np.asarray(th0)[None])
    bx = np.asarray(ctrl.bound_x)[None]
    assert int(tr.status) == 0
    assert np.all(dev_x <= bx * (1 + 1e-12))
    assert np.all(dev_t <= float(ctrl.bound_theta) * (1 + 1e-12))
    assert np.any(dev_x >= bx * (1 - 1e-9)) or np.any(dev_t >= float(ctrl.bound_theta) * (1 - 1e-9))
    # Without projection the same run drifts past the bound.
    free = eqx.tree_at(lambda c: (c.bound_x, c.bound_theta), ctrl,
                       (jnp.full_like(ctrl.bound_x, 1e30), jnp.asarray(1e30)))
    tr_free = aj.simulate(TABLE5, HUMP, free, duration=10.0, noise=noise, saturation=False)
    dev_free = np.abs(np.asarray(tr_free.controller_state.theta) - np.asarray(th0)[None])
    assert int(tr_free.status) != 0 or np.nanmax(dev_free) > float(ctrl.bound_theta)


def test_adapts_to_a_passenger_joining_during_the_ride():
    """78 kg join at t = 2 s (Table 5) without the controller being told: the adaptive bias takes
    up the weight and the strokes return to zero; with Γ = 0 the compartment sags."""
    change = aj.LoadChange.table5(2.0)
    flat = aj.Step(height=0.0)
    adapted = aj.simulate(NOMINAL, flat, _mrac(1e6), duration=12.0, load_change=change)
    fixed = aj.simulate(NOMINAL, flat, _mrac(0.0), duration=12.0, load_change=change)
    assert int(adapted.status) == 0
    sag_adapted = float(jnp.max(jnp.abs(adapted.stroke[-1000:])))
    sag_fixed = float(jnp.max(jnp.abs(fixed.stroke[-1000:])))
    assert sag_adapted < 1e-3 < 0.02 < sag_fixed
    # The motors now carry the passenger's weight between them (78 kg x 9.81 m/s²).
    # (Within 1 %: the bias estimate is still converging exponentially 10 s after the join.)
    assert float(jnp.sum(adapted.force[-1])) == pytest.approx(78 * 9.81, rel=1e-2)


def test_adaptation_freezes_when_a_motor_saturates():
    ctrl = _mrac(1e6)
    # A 0.2 m step: holding the compartment still needs more than the peak force.
    tr = aj.simulate(TABLE5, aj.Step(height=0.2, start=1.0), ctrl, duration=3.0)
    freeze = np.asarray(tr.controller_state.freeze)
    saturated = np.max(np.abs(np.asarray(tr.force_cmd)), axis=1) >= float(NOMINAL.motor.peak_force)
    assert saturated.any()
    assert np.all(freeze[saturated] == 0.0)
    kx = np.asarray(tr.controller_state.k_x)
    frozen = np.where(saturated[:-1] & saturated[1:])[0]
    np.testing.assert_array_equal(kx[frozen + 1], kx[frozen])  # no change while saturated


def test_ablations_switch_off_one_part_each():
    """`ablations`: on the saturating ride above the law without its freeze keeps adapting
    (freeze factor 1 throughout, where the design froze); with Γ = 0 its estimates never move;
    the boxes and rates are scaled, nothing else changes."""
    from ambujax.controllers.mrac import RATES, ablations

    law = eqx.tree_at(lambda c: c.dead_zone, _mrac(1e6), jnp.asarray(0.01))
    parts = ablations(law, rate_factor=2.0, box_factor=5.0)
    assert list(parts) == ["as designed", "adaptation off (Γ = 0)", "every rate × 2",
                           "no saturation freeze", "projection boxes × 5", "no dead zone"]
    assert parts["as designed"] is law
    road = aj.Step(height=0.2, start=1.0)
    free = aj.simulate(TABLE5, road, parts["no saturation freeze"], duration=3.0)
    np.testing.assert_array_equal(np.asarray(free.controller_state.freeze), 1.0)
    assert np.max(np.abs(np.asarray(free.force_cmd))) > float(NOMINAL.motor.peak_force)
    off = aj.simulate(TABLE5, road, parts["adaptation off (Γ = 0)"], duration=3.0)
    kx = np.asarray(off.controller_state.k_x)
    np.testing.assert_array_equal(kx, kx[:1].repeat(len(kx), 0))
    for g in RATES:
        np.testing.assert_array_equal(np.asarray(getattr(parts["every rate × 2"], g)),
                                      2 * np.asarray(getattr(law, g)))
    np.testing.assert_array_equal(np.asarray(parts["projection boxes × 5"].bound_r),
                                  5 * np.asarray(law.bound_r))
    assert float(parts["no dead zone"].dead_zone) == 0.0
    assert "no e-modification" not in parts  # sigma is 0 in this design


@pytest.mark.slow  # one of the suite's heaviest (pytest -m slow runs it)
def test_vmap_over_gains_and_loads_equals_loop():
    lams = jnp.array([2.0, 3.0, 5.0])
    masses = jnp.array([0.0, 78.0, 150.0])

    def run(lam, m):
        params = aj.with_payload(NOMINAL, m, 0.3, -0.2)
        ctrl = _mrac(1e6, lam=jnp.full(3, lam))
        tr = aj.simulate(params, HUMP, ctrl, duration=3.0)
        return aj.ride_metrics(tr)["a_w"]

    batched = jax.jit(jax.vmap(run))(lams, masses)
    for i in range(3):
        assert float(batched[i]) == pytest.approx(float(run(lams[i], masses[i])), rel=1e-10)


# Slow-marked (each costs a compile): by default the gradient with respect to every MRAC design
# variable (lam, zeta, k_ff, the adaptation rates, with V0 and C_a) is checked against central
# differences by analysis/test_optimize.py::
# test_gradients_of_objective_and_constraints_match_finite_differences (the MRAC design
# problem), and the same adaptive laws under the augmented MRAC by
# controllers/test_registry.py.
@pytest.mark.parametrize("name", [pytest.param("lam", marks=pytest.mark.slow),
                                  pytest.param("zeta", marks=pytest.mark.slow),
                                  pytest.param("gamma", marks=pytest.mark.slow)])
def test_grad_matches_central_differences(name):
    def f(x):
        kw = {"lam": (2 * jnp.pi * 0.5,) * 3, "zeta": (1.0,) * 3, "gamma": 1e6}
        kw[name] = jnp.full(3, x) if name != "gamma" else x
        g = kw.pop("gamma")
        ctrl = MRAC.from_params(NOMINAL, gamma_x=g, gamma_r=g, gamma_theta=g,
                                lam=kw["lam"], zeta=kw["zeta"])
        # saturation=False: the smooth saturation is only C¹ at its knee (80 % of the peak),
        # which the forces here approach; a finite difference across that kink is not
        # fourth-order accurate, whereas the AD gradient is exact either way.
        tr = aj.simulate(TABLE5, HUMP, ctrl, duration=3.0, saturation=False)
        return aj.ride_metrics(tr)["a_w"]

    x0 = {"lam": 2 * np.pi * 0.5, "zeta": 1.0, "gamma": 1e6}[name]
    f = jax.jit(f)
    g = float(jax.grad(f)(jnp.asarray(x0)))

    def central(h):
        return (float(f(x0 + h)) - float(f(x0 - h))) / (2 * h)

    # A small plain central step: the box projection makes the metric piecewise smooth (an
    # estimate touching its bound is a kink), so a 1 % step would average over kinks; at 1e-5 the
    # difference is the local derivative (round-off here is ~1e-9 relative).
    fd = central(1e-5 * x0)
    assert g == pytest.approx(fd, rel=1e-5), (g, fd)
    assert g != 0.0


@pytest.mark.parametrize("kw,match", [
    (dict(lam=(1.0, -2.0, 3.0)), r"MRAC.lam = .* must be > 0"),
    (dict(zeta=(1.0, 1.0)), r"MRAC.zeta has shape \(2,\)"),
    (dict(gamma_x=-1.0), r"MRAC.gamma_x = .* must be >= 0"),
])
def test_bad_mrac_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        MRAC.from_params(NOMINAL, **kw)


def test_preview_bank_is_the_exact_gamma_kernel_chain():
    """Each lag chain of the front-to-rear preview bank is (a/(s+a))^k: its step response is
    1 − e^{−at} Σ_{j<k} (at)^j / j! (the Erlang distribution function), sample for sample."""
    import math

    n, a, dt = 4, 7.0, 1e-3
    ctrl = _mrac(n_preview=n, preview_pole=a)
    phi_l, g_l = ctrl.init(dt).discrete[-2:]
    lag = np.zeros(2 * n)
    t = np.arange(1, 801) * dt
    got = []
    for _ in t:  # a unit step on the heave-like input, zero on the roll-like one
        lag = np.asarray(phi_l) @ lag + np.asarray(g_l) @ np.array([1.0, 0.0])
        got.append(lag.copy())
    got = np.asarray(got)
    for k in range(1, n + 1):
        want = 1 - np.exp(-a * t) * sum((a * t) ** j / math.factorial(j) for j in range(k))
        np.testing.assert_allclose(got[:, k - 1], want, atol=1e-12)
    np.testing.assert_array_equal(got[:, n:], 0.0)


@pytest.mark.slow  # a corner of the preview bank; its exact kernel chain is tested by default
def test_preview_bank_without_feedforward_changes_nothing():
    """With adaptation off and zero feedforward on the lags, the bank is inert: the ride is
    identical to the MRAC without one. A nonzero lag feedforward does change the ride."""
    plain = aj.simulate(NOMINAL, HUMP, _mrac(0.0), duration=3.0)
    bank = aj.simulate(NOMINAL, HUMP, _mrac(0.0, n_preview=3), duration=3.0)
    np.testing.assert_array_equal(np.asarray(plain.force_cmd), np.asarray(bank.force_cmd))
    k_ff = np.zeros((3, 12))
    k_ff[0, 6:9] = 2.0
    fed = aj.simulate(NOMINAL, HUMP, _mrac(0.0, n_preview=3, k_ff=k_ff), duration=3.0)
    assert float(jnp.max(jnp.abs(fed.force_cmd - plain.force_cmd))) > 1.0
    assert float(jnp.max(jnp.abs(fed.controller_state.lag))) > 0.01


def test_loop_constants_of_the_controller_state_are_detected():
    """The simulator hoists the leaves that the controller's step passes through unchanged
    (MRAC's discretized reference model, initial estimates and P) out of the scan carry, and
    keeps every leaf that evolves."""
    from ambujax import simulation as S

    ctrl = _mrac(n_preview=2)
    state = ctrl.init(1e-3)
    fixed = S._invariant_leaves(ctrl, state, jnp.zeros(24), 1e-3)
    leaves = jax.tree_util.tree_leaves(state)
    n_const = len(jax.tree_util.tree_leaves(state.discrete))
    assert fixed == [False] * (len(leaves) - n_const) + [True] * n_const


def test_projected_update_has_the_reverse_mode_rule_of_its_formula():
    """`_adapt` carries a hand-written VJP; it must equal JAX's own derivative of the same
    formula (clip of the Euler step), with entries inside, below and above the box. Its
    second derivative (reverse over reverse, as the sensitivity report's Hessian-vector
    products use it) must match too."""
    from ambujax.controllers.mrac import _adapt

    rng = np.random.default_rng(3)
    m = 13
    k0 = jnp.asarray(rng.normal(size=(m, 3)))
    half = jnp.asarray(rng.uniform(0.05, 0.3, size=(m, 3)))
    args = (k0 + jnp.asarray(rng.normal(scale=0.2, size=(m, 3))),  # gains, some outside
            jnp.asarray(rng.normal(size=m)), jnp.asarray(rng.normal(size=3)),
            jnp.asarray(0.7), jnp.asarray(0.3), jnp.asarray(rng.uniform(0.5, 2, size=(m, 1))),
            k0, half)

    def plain(g, phi, epb, rate, leak, gam, k0_, half_):
        pre = g - rate * gam * (jnp.outer(phi, epb) + leak * (g - k0_))
        return jnp.clip(pre, k0_ - half_, k0_ + half_)

    out, vjp = jax.vjp(_adapt, *args)
    ref, vjp_ref = jax.vjp(plain, *args)
    np.testing.assert_allclose(out, ref, rtol=1e-14)
    lo, hi = np.asarray(k0 - half), np.asarray(k0 + half)
    inside = (np.asarray(ref) > lo) & (np.asarray(ref) < hi)
    assert 0 < inside.sum() < inside.size  # both regimes are exercised
    ct = jnp.asarray(rng.normal(size=(m, 3)))
    for a, b in zip(vjp(ct), vjp_ref(ct)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)

    def second(fn):
        return jax.grad(lambda g: jnp.sum(jax.vjp(fn, g, *args[1:])[1](ct)[1] ** 2))(args[0])

    # Second order: one more level of rounding in both, hence 1e-10 instead of 1e-12.
    np.testing.assert_allclose(second(_adapt), second(plain), rtol=1e-10, atol=1e-14)


def _rate_formula(u, err, pe, peak, dz, sigma, dt):
    """The freeze / dead-zone / leakage chain of `_rate`, written plainly for autodiff."""
    s = jnp.clip((jnp.abs(u) / peak - 0.85) / 0.15, 0.0, 1.0)
    f = 1.0 - s * s * (3.0 - 2.0 * s)
    freeze = jnp.prod(f)
    vpe = err @ pe
    zone = jnp.where(dz > 0, jnp.clip((vpe - dz) / jnp.where(dz > 0, dz, 1.0), 0.0, 1.0), 1.0)
    return freeze, pe[3:], dt * freeze * zone, sigma * jnp.linalg.norm(pe[3:])


@pytest.mark.parametrize("dead_zone", [0.0, 0.5])
def test_adaptation_rate_has_the_reverse_mode_rule_of_its_formula(dead_zone):
    """`_rate` (freeze factor near saturation, dead zone, e-modification) carries a hand-written
    VJP; it must equal JAX's derivative of the plain formula, with two motors inside the freeze
    band (85–100 % of the peak) and two below it, then with one beyond the peak (frozen), the
    dead zone's ramp active and the leakage on. Second order (reverse over reverse) must match
    too."""
    from ambujax.controllers.mrac import _rate

    rng = np.random.default_rng(11)
    peak = 1488.0
    u = jnp.asarray([0.9 * peak, -0.95 * peak, -0.5 * peak, 0.3 * peak])
    a = rng.normal(size=(6, 6))
    p_mat = jnp.asarray(a @ a.T + 6 * np.eye(6))
    err = jnp.asarray(rng.normal(scale=0.1, size=6))
    vpe = float(err @ p_mat @ err)
    # dz chosen so that the ramp (dz < eᵀPe < 2 dz) is active when the dead zone is on.
    dz = jnp.asarray(0.0 if dead_zone == 0.0 else vpe / 1.5)
    args = (u, err, p_mat @ err, jnp.asarray(peak), dz, jnp.asarray(0.3))
    dt = 1e-3
    out = _rate(*args, dt)
    ref = _rate_formula(*args, dt)
    for a_, b_ in zip(out, ref):
        np.testing.assert_allclose(a_, b_, rtol=1e-14)
    assert 0.0 < float(out[0]) < 1.0  # the freeze factor is on its ramp
    cts = (jnp.asarray(0.7), jnp.asarray(rng.normal(size=3)), jnp.asarray(-1.3), jnp.asarray(0.4))
    got = jax.vjp(lambda *x: _rate(*x, dt), *args)[1](cts)
    want = jax.vjp(lambda *x: _rate_formula(*x, dt), *args)[1](cts)
    for i, (a_, b_) in enumerate(zip(got, want)):
        np.testing.assert_allclose(a_, b_, rtol=1e-11, atol=1e-15, err_msg=f"argument {i}")
    assert float(jnp.max(jnp.abs(got[0]))) > 0  # the freeze band passes gradient to u
    if dead_zone:
        assert float(got[4]) != 0.0
    beyond = (u.at[2].set(1.2 * peak),) + args[1:]
    assert float(_rate(*beyond, dt)[0]) == 0.0
    for a_, b_ in zip(jax.vjp(lambda *x: _rate(*x, dt), *beyond)[1](cts),
                      jax.vjp(lambda *x: _rate_formula(*x, dt), *beyond)[1](cts)):
        np.testing.assert_allclose(a_, b_, rtol=1e-11, atol=1e-15)

    def second(fn):
        return jax.grad(lambda e: sum(
            jnp.sum(g ** 2) for g in jax.vjp(lambda *x: fn(*x, dt), args[0], e, *args[2:])[1](
                cts)[:2]))(args[1])

    # Second order: the rounding of both first-order rules is differentiated once more (through
    # the squared norm and the smoothstep), hence 1e-9 instead of the first order's 1e-11.
    np.testing.assert_allclose(second(_rate), second(_rate_formula), rtol=1e-9, atol=1e-14)

def test_bad_preview_settings():
    with pytest.raises(ValueError, match="n_preview"):
        _mrac(n_preview=-1)
    with pytest.raises(ValueError, match=r"\(3, 10\)"):
        _mrac(n_preview=2, k_ff=np.zeros((3, 6)))
