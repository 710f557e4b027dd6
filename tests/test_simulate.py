"""The sampled-data simulator against an independent scipy reference, and its transformations."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ambujax import model as M
from ambujax import params as P
from ambujax import road as R
from ambujax import simulation as S
from ambujax.controllers import Passive, Skyhook

SPEED = 20 / 3.6  # m/s
HUMP_START = 1.0  # m
DURATION = 2.5  # s: front and rear axles over the hump, and the ringing after


def _watt_numpy(s, length=3.7, h=0.1):
    """The Watt hump written independently of ambujax.road (circular arc)."""
    rad = (length ** 2 / 4 + h ** 2) / (2 * h)
    x = s - HUMP_START
    inside = (x >= 0) & (x <= length)
    z = np.sqrt(np.clip(rad ** 2 - (x - length / 2) ** 2, 0, None)) - (rad - h)
    return np.where(inside, z, 0.0)


def _road_numpy(t, wheelbase):
    front = _watt_numpy(SPEED * t)
    rear = _watt_numpy(SPEED * t - wheelbase)
    return np.array([front, front, rear, rear])


def _continuous(params):
    m = M.build_model(params, "isolated")
    ss = M.state_space(m)
    acc = M.acceleration_output(m, m.patient_rows[:1])
    vel = M.velocity_output(m, m.comp_mount_rows)
    return m, (np.asarray(v) for v in (ss.a, ss.b_u, ss.b_r, acc.c, acc.d_u, vel.c))


def _kinks(wheelbase):
    """Times where the road slope jumps (hump edges under each axle)."""
    ts = [HUMP_START / SPEED, (HUMP_START + 3.7) / SPEED,
          (HUMP_START + wheelbase) / SPEED, (HUMP_START + 3.7 + wheelbase) / SPEED]
    return sorted(t for t in ts if 0 < t < DURATION)


def _ride_over_kinks(a, br, wheelbase, t_eval):
    """States of ``ẋ = A x + B_r r(t)`` from rest over the Watt-hump ride, by DOP853 (tight
    tolerances), restarted at every road kink; (len(t_eval), n)."""
    def f(t, x):
        return a @ x + br @ _road_numpy(np.array(t), wheelbase)

    edges = [0.0] + _kinks(wheelbase) + [DURATION]
    x0 = np.zeros(a.shape[0])
    xs = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = t_eval[(t_eval >= lo) & (t_eval < hi)]
        sol = solve_ivp(f, (lo, hi), x0, method="DOP853", rtol=1e-11, atol=1e-13,
                        t_eval=np.concatenate([sel, [hi]]))
        xs.append(sol.y[:, :-1])
        x0 = sol.y[:, -1]
    return np.concatenate(xs, axis=1).T


def _reference_passive(params, t_eval):
    _, (a, bu, br, ca, du, _) = _continuous(params)
    return _ride_over_kinks(a, br, float(params.geometry.wheelbase), t_eval) @ ca.T[:, 0]


def _reference_skyhook(params, gain, dt, n, continuous=False):
    """Skyhook with the force sampled and held (as ambujax does), or applied continuously."""
    _, (a, bu, br, ca, du, cv) = _continuous(params)
    wb = float(params.geometry.wheelbase)
    if continuous:
        def f(t, x):
            return a @ x + bu @ (-gain * (cv @ x)) + br @ _road_numpy(np.array(t), wb)

        t_eval = np.arange(n) * dt
        sol = solve_ivp(f, (0, t_eval[-1]), np.zeros(a.shape[0]), method="DOP853",
                        rtol=1e-11, atol=1e-13, t_eval=t_eval)
        x = sol.y.T
        u = -gain * x @ cv.T
        return x @ ca.T[:, 0] + u @ du.T[:, 0]
    x = np.zeros(a.shape[0])
    out = np.empty(n)
    for k in range(n):
        u = -gain * (cv @ x)
        out[k] = ca[0] @ x + du[0] @ u
        sol = solve_ivp(lambda t, xx: a @ xx + bu @ u + br @ _road_numpy(np.array(t), wb),
                        (k * dt, (k + 1) * dt), x, method="DOP853", rtol=1e-11, atol=1e-14)
        x = sol.y[:, -1]
    return out


def test_passive_matches_scipy_reference():
    p = P.Params()
    tr = S.simulate(p, R.WattHump(start=HUMP_START), Passive(), speed=SPEED, duration=DURATION)
    ref = _reference_passive(p, np.asarray(tr.t))
    err = np.max(np.abs(np.asarray(tr.pelvis_acc) - ref)) / np.max(np.abs(ref))
    assert err <= 1e-3, err
    # FOH of a smooth road is second-order accurate: halving dt shrinks the error (~4x).
    tr2 = S.simulate(p, R.WattHump(start=HUMP_START), Passive(), speed=SPEED, duration=DURATION,
                     dt=5e-4)
    ref2 = _reference_passive(p, np.asarray(tr2.t))
    err2 = np.max(np.abs(np.asarray(tr2.pelvis_acc) - ref2)) / np.max(np.abs(ref2))
    assert err2 < 0.5 * err


def test_weighted_acceleration_matches_continuous_filter_reference():
    """Wk at the pelvis: the plant *and* the Wk filter integrated together as one continuous
    system by scipy (DOP853) against ambujax's weighted output (the exact discretization of the
    same cascade, with the filter evaluated after the loop by the blocked recurrence). Over
    several blocks of `_filter_outputs`, so block joins are covered."""
    from ambujax import comfort

    p = P.Params()
    tr = S.simulate(p, R.WattHump(start=HUMP_START), Passive(), speed=SPEED, duration=DURATION)
    m, (a, bu, br, ca, du, _) = _continuous(p)
    acc = M.acceleration_output(m, m.patient_rows[:1])
    dr = np.asarray(acc.d_r)
    ak, bk, ck, _ = (np.asarray(v) for v in comfort.weighting_state_space("Wk"))
    nx, nk = a.shape[0], ak.shape[0]
    big = np.block([[a, np.zeros((nx, nk))], [bk @ ca, ak]])
    big_r = np.concatenate([br, bk @ dr])
    states = _ride_over_kinks(big, big_r, float(p.geometry.wheelbase), np.asarray(tr.t))
    ref = states[:, nx:] @ ck[0]
    got = np.asarray(tr.pelvis_wk)
    # The road is exact piecewise linear only at kinks; FOH elsewhere: same bound as the
    # unweighted comparison above.
    assert np.max(np.abs(got - ref)) / np.max(np.abs(ref)) <= 1e-3
    # The filter part alone is exact: the same recurrence stepped one sample at a time.
    seg = S._segment(p, "isolated", 1e-3, jnp.float64)
    r = np.asarray(tr.road)
    r1 = np.concatenate([r[1:], np.asarray(S.wheel_inputs(
        R.WattHump(start=HUMP_START), SPEED, p.geometry.wheelbase, np.array([DURATION])))])
    drive = np.asarray(seg.filter_drive(tr.x, tr.force, r, r1))
    step = _stepped_filters(drive, 1e-3)
    blocked = np.asarray(S._filter_outputs(jnp.asarray(drive), 1e-3))
    assert np.max(np.abs(blocked - step)) <= 1e-12 * np.max(np.abs(step))


def _stepped_filters(drive, dt):
    """The Wk/Wj filters' outputs ``y_k = C ξ_k`` of ``ξ_{k+1} = Φ_f ξ_k + d_k``, ``ξ_0 = 0``,
    stepped one sample at a time in numpy (``Φ_f`` by scipy's expm, block diagonal)."""
    from scipy.linalg import expm

    from ambujax import comfort

    nf = drive.shape[1]
    phi, c_mat = np.zeros((nf, nf)), np.zeros((len(S._FILTERS), nf))
    i = 0
    for j, name in enumerate(S._FILTERS):
        a, _, c, _ = (np.asarray(v) for v in comfort.weighting_state_space(name))
        k = a.shape[0]
        phi[i:i + k, i:i + k], c_mat[j, i:i + k] = expm(a * dt), c[0]
        i += k
    xi, out = np.zeros(nf), np.empty((len(drive), len(S._FILTERS)))
    for k in range(len(drive)):
        out[k] = c_mat @ xi
        xi = phi @ xi + drive[k]
    return out


@pytest.mark.parametrize("blocks,n", [((64,), 1237), ((8,), 1237), ((8, 8), 1237),
                                      ((16, 8), 1000), ((4, 4, 4), 1237), ((8, 8), 5)])
def test_blocked_filter_recurrence_is_the_recurrence(blocks, n):
    """`_filter_outputs` with one, two or three levels of blocks (`_blocked_recurrence`) gives
    the Wk/Wj filters' recurrence ``ξ_{k+1} = Φ_f ξ_k + d_k``, ``y_k = C ξ_k`` stepped one
    sample at a time, for lengths that fill no block exactly and one shorter than a block."""
    from ambujax import comfort

    dt = 1e-3
    nf = sum(comfort.weighting_state_space(name)[0].shape[0] for name in S._FILTERS)
    drive = np.random.default_rng(n).standard_normal((n, nf))
    want = _stepped_filters(drive, dt)
    got = np.asarray(S._filter_outputs(jnp.asarray(drive), dt, blocks))
    assert got.shape == (n, 2)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.max(np.abs(want)))


def test_passive_ride_steps_the_plant_state_alone():
    """A passive ride's loop forms the plant state only (`simulation._reads_sensors`): it is
    the ride of a controller that reads every sensor and commands nothing (a skyhook of gain
    0, whose loop steps the readings too), and sensor errors, read by nothing, change
    nothing."""
    p = P.Params()
    road = R.WattHump(start=HUMP_START)
    kw = dict(speed=SPEED, duration=1.5)
    passive = S.simulate(p, road, Passive(), **kw)
    reading = S.simulate(p, road, Skyhook(0.0), **kw)
    noisy = S.simulate(p, road, Passive(), noise=S.SensorNoise(
        std=(1e-4, 1e-3, 1e-3, 1e-3, 1e-2, 1e-2), seed=4), **kw)
    for name in ("x", "pelvis_wk", "head_wj", "stroke", "tyre_force"):
        want = np.asarray(getattr(reading, name))
        for got in (passive, noisy):
            np.testing.assert_allclose(np.asarray(getattr(got, name)), want, rtol=0,
                                       atol=1e-12 * np.max(np.abs(want)), err_msg=name)
    assert np.max(np.abs(np.asarray(passive.x))) > 0


def test_save_metrics_is_the_metrics_of_the_trajectory():
    """``simulate(..., save="metrics")`` is `ride_metrics` of the ride's trajectory, under jit
    and grad too (one program that forms only what the metrics read); a failed ride's metrics
    are NaN there as well; a `save` it does not know is refused, naming the choices."""
    p = P.Params()
    road = R.WattHump(start=HUMP_START)
    kw = dict(speed=SPEED, duration=1.0)
    traj = S.simulate(p, road, Skyhook(3000.0), **kw)
    want = S.ride_metrics(traj)
    got = S.simulate(p, road, Skyhook(3000.0), save="metrics", **kw)
    assert set(got) == set(S.METRICS)
    for k in S.METRICS:
        assert float(got[k]) == pytest.approx(float(want[k]), rel=1e-12, abs=1e-300), k
    # The metrics read none of the outputs the assembly forms in its second product
    # (`_METRIC_OUTPUTS`), which a program of the metrics alone then leaves out.
    others = S._OUTPUTS[S._METRIC_OUTPUTS:]
    blind = eqx.tree_at(lambda t: [getattr(t, n) for n in others], traj,
                        [jnp.full_like(getattr(traj, n), jnp.nan) for n in others])
    assert all(float(v) == float(want[k]) for k, v in S.ride_metrics(blind).items())

    def a_w(volume, save):
        q = eqx.tree_at(lambda q: q.air_spring.volume, p, volume)
        out = S.simulate(q, road, Skyhook(3000.0), save=save, **kw)
        return (out if save == "metrics" else S.ride_metrics(out))["a_w"]

    v0 = jnp.asarray(p.air_spring.volume)
    g = {save: float(jax.jit(jax.grad(a_w), static_argnums=1)(v0, save)) for save in S.SAVE}
    assert g["metrics"] == pytest.approx(g["trajectory"], rel=1e-10) and g["metrics"] != 0
    failed = jax.jit(lambda v: a_w(v, "metrics"))(jnp.asarray(-1e-3))  # traced: not refused
    assert np.isnan(float(failed))
    with pytest.raises(ValueError, match=r"save = 'metric' is not one of 'trajectory'"):
        S.simulate(p, road, save="metric", **kw)


def test_skyhook_matches_sampled_data_reference():
    p = P.Params()
    gain, dt = 3000.0, 1e-3
    n = int(1.6 / dt)  # through the rear axle's hump passage; keeps the 1600 scipy calls fast
    tr = S.simulate(p, R.WattHump(start=HUMP_START), Skyhook(gain), speed=SPEED, duration=n * dt,
                    saturation=False)
    ref = _reference_skyhook(p, gain, dt, n)
    err = np.max(np.abs(np.asarray(tr.pelvis_acc) - ref)) / np.max(np.abs(ref))
    assert err <= 1e-3, err


# Slow-marked (about 15 s of compilations): by default the sampled skyhook is checked exactly
# against a sampled-data reference (test_skyhook_matches_sampled_data_reference), and sampled
# feedback converging at first order to the continuous element it reproduces by
# controllers/test_output_feedback.py (the stroke and stroke-rate blocks).
@pytest.mark.slow
def test_sampled_skyhook_converges_to_continuous_skyhook():
    p = P.Params()
    gain = 3000.0
    errs = []
    for dt in (2e-3, 1e-3, 5e-4):
        n = int(round(DURATION / dt))
        tr = S.simulate(p, R.WattHump(start=HUMP_START), Skyhook(gain), speed=SPEED,
                        duration=DURATION, dt=dt, saturation=False)
        ref = _reference_skyhook(p, gain, dt, n, continuous=True)
        disp = np.asarray(tr.patient_disp[:, 0])
        # Compare the pelvis acceleration smoothed over 10 ms windows: the sampled force jumps at
        # each sample, which the continuous reference does not, but the motion converges.
        k = int(round(0.01 / dt))
        acc = np.asarray(tr.pelvis_acc)
        sm = np.convolve(acc, np.ones(k) / k, "valid")
        sm_ref = np.convolve(ref, np.ones(k) / k, "valid")
        errs.append(np.max(np.abs(sm - sm_ref)) / np.max(np.abs(sm_ref)))
        assert np.all(np.isfinite(disp))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.6 * errs[1]  # first order in dt


def _metric(v0=0.00724994, c_a=10.0, m_pc=1105.0, length=2.9595, gain=3000.0):
    p = P.Params()
    p = eqx.tree_at(lambda q: (q.air_spring.volume, q.air_spring.damping, q.compartment.mass,
                               q.geometry.avi_length), p, (v0, c_a, m_pc, length))
    tr = S.simulate(p, R.WattHump(start=HUMP_START), Skyhook(gain), speed=SPEED, duration=3.0)
    return S.ride_metrics(tr)["a_w"]


# Slow-marked: each costs a compile. By default the gradient of the hardware variables (V0,
# C_a) and of every controller's tunables is checked against finite differences by
# tests/controllers/test_registry.py; the geometry's gradient path by test_model.
_SLOW = pytest.mark.slow
@pytest.mark.parametrize("name,x0", [pytest.param("v0", 0.00724994, marks=_SLOW),
                                     pytest.param("c_a", 10.0, marks=_SLOW),
                                     pytest.param("m_pc", 1105.0, marks=_SLOW),
                                     pytest.param("length", 2.9595, marks=_SLOW),
                                     pytest.param("gain", 3000.0, marks=_SLOW)])
def test_grad_matches_central_differences(name, x0):
    f = jax.jit(lambda x: _metric(**{name: x}))
    g = float(jax.grad(f)(jnp.asarray(x0)))

    def central(h):
        return (float(f(x0 + h)) - float(f(x0 - h))) / (2 * h)

    # Richardson-extrapolated central differences (4th order) with a moderate step: the metric
    # carries ~1e-13 relative round-off from 3000 exactly-discretized steps, which a tiny step
    # (1e-5 x) would amplify beyond the 1e-5 tolerance; a 1 % step keeps it negligible.
    h = 1e-2 * abs(x0)
    fd = (4 * central(h / 2) - central(h)) / 3
    assert g == pytest.approx(fd, rel=1e-5), (g, fd)
    assert g != 0.0


def test_vmap_over_params_and_roads_equals_loop():
    base = P.Params()
    vols = jnp.array([0.004, 0.00724994, 0.02])
    heights = jnp.array([0.06, 0.1, 0.08])

    def run(v0, h):
        p = eqx.tree_at(lambda q: q.air_spring.volume, base, v0)
        tr = S.simulate(p, R.WattHump(height=h, start=HUMP_START), Skyhook(2000.0), speed=SPEED,
                        duration=2.0)
        return S.ride_metrics(tr)["a_w"], tr.stroke

    batched = jax.vmap(run)(vols, heights)
    for i in range(3):
        one = run(vols[i], heights[i])
        np.testing.assert_allclose(batched[0][i], one[0], rtol=1e-10)
        np.testing.assert_allclose(batched[1][i], one[1], rtol=1e-9, atol=1e-14)


@pytest.mark.slow  # 15 s; the float32 path runs by default in test_stiff_design_float32
def test_float32_selectable_and_close_to_float64():
    p = P.Params()
    road = R.WattHump(start=HUMP_START)
    t64 = S.simulate(p, road, Skyhook(3000.0), speed=SPEED, duration=3.0)
    t32 = S.simulate(p, road, Skyhook(3000.0), speed=SPEED, duration=3.0, dtype=jnp.float32)
    assert t32.x.dtype == jnp.float32 and t64.x.dtype == jnp.float64
    a64 = float(S.ride_metrics(t64)["a_w"])
    a32 = float(S.ride_metrics(t32)["a_w"])
    assert a32 == pytest.approx(a64, rel=1e-3)


def test_no_recompilation_for_new_values():
    """From a cleared cache the first ride compiles the simulator exactly once (so the count
    is live), and new values of every kind then reuse that program."""
    p = P.Params()
    jax.clear_caches()
    cold = S.traces()
    S.simulate(p, R.WattHump(start=HUMP_START), Skyhook(1000.0), speed=5.0, duration=1.0)
    before = S.traces()
    assert before == cold + 1
    p2 = eqx.tree_at(lambda q: q.air_spring.volume, p, 0.01)
    S.simulate(p2, R.WattHump(height=0.07, start=HUMP_START), Skyhook(2500.0), speed=7.0,
               duration=1.0)
    assert S.traces() == before


def test_saturation_is_smooth_and_bounded():
    f = jnp.linspace(-5000.0, 5000.0, 2001)
    out = S.saturate(f, 1488.0)
    assert float(jnp.max(jnp.abs(out))) < 1488.0
    np.testing.assert_allclose(S.saturate(jnp.array([100.0, -1000.0]), 1488.0), [100.0, -1000.0])
    slope = jax.vmap(jax.grad(lambda x: S.saturate(x, 1488.0)))(f)
    assert float(jnp.min(slope)) > 0.0  # the gradient never vanishes
    knee = 0.8 * 1488.0
    left = jax.grad(lambda x: S.saturate(x, 1488.0))(knee - 1e-9)
    right = jax.grad(lambda x: S.saturate(x, 1488.0))(knee + 1e-9)
    assert float(left) == pytest.approx(float(right), rel=1e-6)


def test_saturated_force_stays_below_peak():
    # A stiff air spring (V0 = 1 L) makes the compartment follow the step, so skyhook demands more
    # than the motor can give.
    p = eqx.tree_at(lambda q: q.air_spring.volume, P.Params(), 0.001)
    tr = S.simulate(p, R.Step(height=0.05, start=HUMP_START), Skyhook(5000.0), speed=SPEED,
                    duration=2.0)
    assert float(jnp.max(jnp.abs(tr.force_cmd))) > 1488.0  # the command exceeds the limit...
    assert float(jnp.max(jnp.abs(tr.force))) <= 1488.0  # ...the motor does not



def _saturate_formula(force, peak, knee=0.8):
    """The smooth saturation, written plainly (independently of ambujax) for autodiff."""
    lin, span = knee * peak, (1.0 - knee) * peak
    soft = jnp.sign(force) * (lin + span * jnp.tanh((jnp.abs(force) - lin) / span))
    return jnp.where(jnp.abs(force) <= lin, force, soft)


def test_loop_saturation_has_the_reverse_mode_rule_of_its_formula():
    """The loop applies the saturation through `_saturate`, whose VJP is written out; values,
    first and second derivatives with respect to the force and the peak must equal JAX's
    derivatives of the plain formula, on both sides of the knee and for both signs."""
    f = jnp.asarray([100.0, -1000.0, 1300.0, -1400.0, 3000.0, -2500.0])  # 3 linear, 3 not
    peak = jnp.asarray(1488.0)
    for fn in (S.saturate, S._saturate):
        np.testing.assert_allclose(fn(f, peak), _saturate_formula(f, peak), rtol=1e-14)
    ct = jnp.asarray([0.3, -1.1, 0.7, 2.0, -0.4, 1.5])
    got = jax.vjp(S._saturate, f, peak)[1](ct)
    want = jax.vjp(_saturate_formula, f, peak)[1](ct)
    for a, b in zip(got, want):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    assert float(got[1]) != 0.0

    def second(fn):
        return jax.grad(lambda x, p: jnp.sum(jax.vjp(fn, x, p)[1](ct)[0] ** 2)
                        + jax.vjp(fn, x, p)[1](ct)[1] ** 2, argnums=(0, 1))(f, peak)

    # Second order: one more level of rounding on each side, hence 1e-10 instead of 1e-12.
    for a, b in zip(second(S._saturate), second(_saturate_formula)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-15)


def test_split_joins_the_cotangents_of_its_pieces():
    from ambujax._ops import split

    x = jnp.arange(10.0) ** 1.5

    def pieces(fn):
        a, b, c = fn(x)
        return jnp.sum(jnp.sin(a)) * jnp.sum(b ** 2) + jnp.prod(c)

    got = jax.grad(lambda v: pieces(lambda _: split(v, (3, 5, 2))))(x)
    want = jax.grad(lambda v: pieces(lambda _: (v[:3], v[3:8], v[8:])))(x)
    np.testing.assert_allclose(got, want, rtol=1e-15)
    with pytest.raises(ValueError, match="add up to 9"):
        split(x, (4, 5))


def _adjoint_case(name):
    """(params, road, controller, speed, simulate keywords) of a ride for the adjoint tests."""
    from ambujax.controllers.mrac import MRAC

    params = P.table5()
    # unroll=1 compiles several times faster; the rule does not depend on the unrolling.
    if name == "mrac":  # saturating step, noisy sensors, leakage, dead zone, preview bank
        ctrl = MRAC.from_params(P.Params(), gamma_x=1e6, gamma_r=1e6, gamma_theta=1e6,
                                sigma=0.1, dead_zone=1e-4, n_preview=1)
        kw = dict(noise=S.SensorNoise(std=(1e-4, 1e-3, 1e-3, 1e-3, 1e-2, 1e-2), seed=4),
                  unroll=1)
        return params, R.Step(height=0.2, start=1.0), ctrl, SPEED, kw
    # A passenger joining: two stretches, two loops.
    kw = dict(load_change=S.LoadChange.table5(0.5, P.Params()), unroll=1)
    return params, R.WattHump(start=HUMP_START), Skyhook(2500.0), SPEED, kw


# Both slow-marked (the MRAC one compiles JAX's generic reverse mode of the whole loop, about
# 35 s): by default the loop's rule is checked against finite differences, for the MRAC design
# problem in analysis/test_optimize.py and for every registered controller in
# controllers/test_registry.py.
@pytest.mark.parametrize("name", [pytest.param("mrac", marks=pytest.mark.slow),
                                  pytest.param("skyhook", marks=pytest.mark.slow)])
def test_loop_adjoint_equals_generic_reverse_mode(name, monkeypatch):
    """The loop's own reverse-mode rule (`_plant_loop`: F and G gradients after the loop, no
    zero cotangents for unused outputs) gives JAX's generic gradient of the same scan, with
    respect to every parameter, the controller and the speed; including an output that reads
    the recorded controller state."""
    params, road, ctrl, speed, kw = _adjoint_case(name)

    def f(p, c, v):
        tr = S.simulate(p, road, c, speed=v, duration=0.8, **kw)
        m = S.ride_metrics(tr)
        extra = jax.tree_util.tree_leaves(tr.controller_state)
        rec = sum(jnp.sum(jnp.sin(leaf[-1])) for leaf in extra if leaf.size)
        return m["a_w"] + 1e-4 * m["rms_force"] + 1e-3 * rec

    grads = {}
    for adjoint in (True, False):
        monkeypatch.setattr(S, "_LOOP_ADJOINT", adjoint)
        grads[adjoint] = jax.jit(jax.grad(f, argnums=(0, 1, 2)))(params, ctrl,
                                                                  jnp.asarray(speed))
    a = jax.tree_util.tree_leaves(grads[True])
    b = jax.tree_util.tree_leaves(grads[False])
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12 * max(1.0, float(jnp.max(
            jnp.abs(y)))))
    if name == "mrac":
        assert float(jnp.max(jnp.abs(grads[True][1].gamma_x))) > 0
        assert float(jnp.abs(grads[True][0].air_spring.volume)) > 0


@pytest.mark.slow
def test_loop_adjoint_second_order_equals_generic(monkeypatch):
    """Reverse over reverse through the loop's rule (the sensitivity report's exact
    Hessian-vector products) equals it through JAX's generic rule. Slow (about 45 s: two
    second-order programs to compile)."""
    params, road, ctrl, speed, kw = _adjoint_case("mrac")

    def f(x):
        p = eqx.tree_at(lambda q: (q.air_spring.volume, q.compartment.mass), params,
                        (x[0], x[1]))
        c = eqx.tree_at(lambda m: m.lam, ctrl, ctrl.lam * x[2])
        return S.ride_metrics(S.simulate(p, road, c, speed=speed, duration=0.4, **kw))["a_w"]

    x0 = jnp.asarray([float(params.air_spring.volume), float(params.compartment.mass), 1.0])
    v = jnp.asarray([1e-3, 10.0, 0.1])
    hvp = {}
    for adjoint in (True, False):
        monkeypatch.setattr(S, "_LOOP_ADJOINT", adjoint)
        hvp[adjoint] = jax.jit(jax.grad(lambda x: jax.grad(f)(x) @ v))(x0)
    np.testing.assert_allclose(hvp[True], hvp[False], rtol=1e-8)
    assert float(jnp.max(jnp.abs(hvp[True]))) > 0

def test_replayed_commands_are_the_closed_loop_ride():
    """A controller's commanded forces played back open loop (`feedforward`, motors otherwise
    off) give the same ride, sample for sample. (The gradient with respect to the schedule is
    checked against central differences by analysis/test_bound.py.)"""
    params, road = P.Params(), R.WattHump(start=HUMP_START)
    kw = dict(speed=SPEED, duration=1.5, dt=2e-3)
    closed = S.simulate(params, road, Skyhook(3000.0), **kw)
    replay = S.simulate(params, road, Passive(), feedforward=closed.force_cmd, **kw)
    for field in ("stroke", "force", "force_cmd", "pelvis_wk", "x"):
        np.testing.assert_allclose(getattr(replay, field), getattr(closed, field), rtol=0,
                                   atol=1e-12)
    assert float(jnp.max(jnp.abs(closed.force_cmd))) > 100.0  # the motors did act


@pytest.mark.parametrize("kwargs,match", [
    (dict(feedforward=np.zeros((10, 4))), r"feedforward has shape \(10, 4\); it must be "
                                          r"\(500, 4\)"),
    (dict(feedforward=np.full((500, 4), np.nan)),
     r"feedforward\[0, 0\] = nan is not finite \(2000 entries"),
    (dict(feedforward="forces"), r"feedforward = 'forces' must be a \(500, 4\) array"),
    (dict(feedforward=np.zeros((500, 4)), config="nonisolated"),
     r"a feedforward force cannot act"),
])
def test_bad_feedforward(kwargs, match):
    with pytest.raises(ValueError, match=match):
        S.simulate(P.Params(), R.Step(), Passive(), speed=SPEED, duration=1.0, dt=2e-3,
                   **kwargs)


@pytest.mark.parametrize("kwargs,match", [
    (dict(dt=0.0), r"dt = 0.0 is out of range; it must be > 0 s"),
    (dict(duration=0.0), r"duration = 0.0 is out of range; it must be > 0 s"),
    (dict(duration=1e-4), r"duration = 0.0001 s must be at least one sample"),
    (dict(speed=-1.0), r"speed = -1.0 is out of range; it must be in \(0, 100\] m/s"),
    (dict(dt=0.05), r"dt = 0.05 s is too coarse .* fastest mode is 15 Hz"),
    (dict(config="nonisolated", controller=Skyhook(100.0)), r"has no AVI motors"),
    (dict(config="flying"), r"unknown config 'flying'"),
])
def test_bad_simulation_inputs(kwargs, match):
    kw = dict(controller=Passive(), speed=SPEED, duration=1.0)
    kw.update(kwargs)
    controller = kw.pop("controller")
    with pytest.raises(ValueError, match=match):
        S.simulate(P.Params(), R.Step(), controller, **kw)


def test_bad_shapes_and_types():
    with pytest.raises(ValueError, match=r"Skyhook gain has shape \(3,\)"):
        Skyhook(jnp.ones(3))
    with pytest.raises(TypeError, match="road must be an ambujax.road.Road"):
        S.simulate(P.Params(), "watt", Passive())

    class Wrong(Passive):
        def step(self, state, meas, dt):
            return jnp.zeros(3), state

    with pytest.raises(ValueError, match=r"returned a force of shape \(3,\)"):
        S.simulate(P.Params(), R.Step(), Wrong(), duration=0.1)


@pytest.mark.slow  # by default, analysis/test_sweep.py's
# test_unstable_point_is_flagged_and_others_unaffected checks the same in a vmapped batch
def test_unstable_element_of_a_batch_is_flagged_and_others_unaffected():
    gains = jnp.array([3000.0, -20000.0, 1000.0])  # a negative skyhook gain pumps energy in

    def run(g):
        tr = S.simulate(P.Params(), R.WattHump(start=HUMP_START), Skyhook(g), speed=SPEED,
                        duration=4.0, saturation=False)
        return tr.status, S.ride_metrics(tr)["a_w"]

    status, a_w = jax.vmap(run)(gains)
    assert status.tolist() == [S.STATUS_OK, S.STATUS_DIVERGED, S.STATUS_OK]
    assert "diverged" in S.status_message(status[1])
    for i in (0, 2):
        assert float(a_w[i]) == pytest.approx(float(run(gains[i])[1]), rel=1e-12)


# ----------------------------------------------------------------------------------------------
# Stiff but stable designs: the exact discretization far beyond ‖A·dt‖₁ ≈ 7e5 (`ambujax._lti`)

STIFF = {  # legal and stable; each gave NaN (STATUS_NONFINITE) with jax.scipy.linalg.expm
    "avi_damping": (lambda q: q.air_spring.damping, 1e10),  # ‖A·dt‖₁ = 6.5e7
    "air_volume": (lambda q: q.air_spring.volume, 1e-8),  # 4.1e7
    "wheel_mass": (lambda q: q.body.wheel_mass, 1e-5),  # 5.3e7
}
STIFF_DURATION = DURATION  # the ride of the passive reference test above (one compilation)
# A 1e-8 m³ air spring (a 1.3 kHz mode) or a 1e-5 kg wheel (37 kHz) breaks the dt rule at 1 ms,
# which guards the *sampled* quantities (controller, metrics); these tests check that the
# exponential stays exact however stiff the plant, so they run the coarse dt on purpose.
COARSE_OK = dict(allow_coarse_dt=True)
coarse_ok = pytest.mark.filterwarnings("ignore::ambujax.validation.CoarseSampleWarning")


def _stiff(name):
    field, value = STIFF[name]
    return eqx.tree_at(field, P.Params(), jnp.asarray(value))


def _passive_recurrence(params, n, dt):
    """Pelvis acceleration of the passive plant by a numpy recurrence on scipy's exponential of
    the plant (first-order hold of the road samples of `_road_numpy`, as ambujax holds them)."""
    from scipy.linalg import expm

    m = M.build_model(params, "isolated")
    ss = M.state_space(m)
    acc = M.acceleration_output(m, m.patient_rows[:1])
    a, br, c, dr = (np.asarray(v) for v in (ss.a, ss.b_r, acc.c, acc.d_r))
    nx = a.shape[0]
    big = np.zeros((nx + 8, nx + 8))
    big[:nx, :nx], big[:nx, nx:nx + 4], big[nx:nx + 4, nx + 4:] = a, br, np.eye(4)
    e = expm(big * dt)
    phi, g_1 = e[:nx, :nx], e[:nx, nx + 4:] / dt
    g_0 = e[:nx, nx:nx + 4] - g_1
    r = _road_numpy(np.arange(n + 1) * dt, float(params.geometry.wheelbase)).T
    x = np.zeros(nx)
    out = np.empty(n)
    for k in range(n):
        out[k] = c[0] @ x + dr[0] @ r[k]
        x = phi @ x + g_0 @ r[k] + g_1 @ r[k + 1]
    return out


@coarse_ok
@pytest.mark.parametrize("name", sorted(STIFF))
def test_stiff_stable_design_simulates_and_matches_a_scipy_recurrence(name):
    p = _stiff(name)
    tr = S.simulate(p, R.WattHump(start=HUMP_START), Passive(), speed=SPEED,
                    duration=STIFF_DURATION, **COARSE_OK)
    assert int(tr.status) == S.STATUS_OK, S.status_message(tr.status)
    metrics = S.ride_metrics(tr)
    assert all(np.isfinite(float(v)) for v in metrics.values()), metrics
    ref = _passive_recurrence(p, tr.t.shape[0], tr.dt)
    err = np.max(np.abs(np.asarray(tr.pelvis_acc) - ref)) / np.max(np.abs(ref))
    assert err <= 1e-7, err


@coarse_ok
def test_stiff_avi_rides_like_the_rigid_vehicle():
    """A 1e-8 m³ air spring locks the compartment to the body: the isolated model's comfort is
    that of the non-isolated (rigid) one."""
    road = R.WattHump(start=HUMP_START)
    stiff = S.simulate(_stiff("air_volume"), road, Passive(), speed=SPEED,
                       duration=STIFF_DURATION, **COARSE_OK)
    rigid = S.simulate(P.Params(), road, Passive(), config="nonisolated", speed=SPEED,
                       duration=STIFF_DURATION)
    a_stiff = float(S.ride_metrics(stiff)["a_w"])
    a_rigid = float(S.ride_metrics(rigid)["a_w"])
    assert a_stiff == pytest.approx(a_rigid, rel=1e-3)


@coarse_ok
def test_grad_through_a_stiff_design_matches_central_differences():
    """Reverse mode through the 17 squarings of a 1e-5 kg wheel (float64), with respect to
    parameters the ride is sensitive to. (Not the wheel mass itself: at 1e-5 kg its relative
    sensitivity m ∂a_w/∂m / a_w is 2e-9, below the rounding floor of any evaluation.)"""
    base = _stiff("wheel_mass")
    x0 = np.array([4200.0, 287e3, 0.00724994, 1105.0])

    def metric(x):
        p = eqx.tree_at(lambda q: (q.suspension.c_front, q.tyres.k_front, q.air_spring.volume,
                                   q.compartment.mass), base, tuple(x[i] for i in range(4)))
        tr = S.simulate(p, R.WattHump(start=HUMP_START), Passive(), speed=SPEED,
                        duration=STIFF_DURATION, **COARSE_OK)
        return S.ride_metrics(tr)["a_w"]

    g = np.asarray(jax.jit(jax.grad(metric))(jnp.asarray(x0)))
    for i in range(4):
        def central(h):
            e = np.zeros(4)
            e[i] = h
            return (float(metric(jnp.asarray(x0 + e)))
                    - float(metric(jnp.asarray(x0 - e)))) / (2 * h)

        h = 1e-2 * x0[i]
        fd = (4 * central(h / 2) - central(h)) / 3  # Richardson, as in the test above
        assert g[i] == pytest.approx(fd, rel=1e-5), (i, g[i], fd)
        assert g[i] != 0.0


@coarse_ok
def test_stiff_design_float32():
    """float32 reaches the stiff designs too (its own rounding limits the accuracy: the float32
    plant of a 1e-7 m³ air spring rides 0.7 % off the float64 one)."""
    p = eqx.tree_at(lambda q: q.air_spring.volume, P.Params(), jnp.asarray(1e-7))
    road = R.WattHump(start=HUMP_START)
    t32 = S.simulate(p, road, Passive(), speed=SPEED, duration=STIFF_DURATION,
                     dtype=jnp.float32, **COARSE_OK)
    t64 = S.simulate(p, road, Passive(), speed=SPEED, duration=STIFF_DURATION, **COARSE_OK)
    assert int(t32.status) == S.STATUS_OK and t32.x.dtype == jnp.float32
    assert float(S.ride_metrics(t32)["a_w"]) == pytest.approx(
        float(S.ride_metrics(t64)["a_w"]), rel=2e-2)


def test_stages_compose_to_the_ride():
    # The simulator's stages (set-up, loop, assembly), called one after another as the
    # benchmarks' breakdown compiles them, are the ride; with a load change, so the state map
    # at the switch is part of it. A different controller in the loop gives another ride.
    params = P.Params()
    road = R.WattHump(start=0.1)
    load = S.LoadChange.table5(0.25, params)
    ctl = Skyhook(gain=3000.0)
    dt, n = 1e-3, 400
    ride = S.simulate(params, road, ctl, duration=n * dt, dt=dt, load_change=load)

    @eqx.filter_jit
    def staged(params, road, ctl, load):
        params, road, ctl, load = S._cast((params, road, ctl, load), jnp.float64)
        plan = S._plan(params, road, ctl, jnp.asarray(20 / 3.6), load, None,
                       config="isolated", n_steps=n, dt=dt, dtype=jnp.float64, check_dt=True)
        assert len(plan.segments) == 2 and plan.bounds == (0, 250, 400)
        static = S._loop_static(plan, ctl, dt=dt, dtype=jnp.float64, saturation=True,
                                unroll=8, remat=False)
        hists = S._run(plan, ctl, params.motor.peak_force, None, static, True)
        return S._assemble(plan, hists, dt=dt, config="isolated")

    got = staged(params, road, ctl, load)
    # Not bit for bit: XLA fuses the stages differently in the two programs (rounding, 1e-13).
    for name in ("x", "force", "pelvis_wk", "stroke"):
        want = np.asarray(getattr(ride, name))
        np.testing.assert_allclose(np.asarray(getattr(got, name)), want, rtol=0,
                                   atol=1e-10 * np.max(np.abs(want)))
    other = staged(params, road, Passive(), load)
    assert not np.allclose(np.asarray(other.pelvis_wk), np.asarray(ride.pelvis_wk))


def test_random_road_rides_start_without_a_transient():
    # The vehicle starts at rest and in equilibrium on flat ground and the random road fades in
    # (ambujax.road.RUN_IN): no ride's largest pelvis acceleration falls in its first 0.5 s. A
    # road whose heights jumped at t = 0 (the sum of its waves under each wheel) gave first-0.5 s
    # peaks of up to 9x the rest of the ride.
    params = P.Params()

    @jax.jit
    def peaks(g_d_n0, seed, speed):
        tr = S.simulate(params, R.ISO8608(g_d_n0=g_d_n0, seed=seed), config="nonisolated",
                        speed=speed, duration=3.0)
        acc = jnp.abs(tr.pelvis_acc)
        n0 = int(round(0.5 / tr.dt))
        return acc[:n0].max(), acc[n0:].max()

    cases = [(cls, seed, kmh) for cls in "ACE" for seed in (3, 14) for kmh in (30.0, 110.0)]
    first, rest = jax.vmap(peaks)(
        jnp.array([R.iso8608_class_level(c) for c, _, _ in cases]),
        jnp.array([s for _, s, _ in cases]), jnp.array([k / 3.6 for _, _, k in cases]))
    first, rest = np.asarray(first), np.asarray(rest)
    assert np.all(rest > 0)
    assert np.all(first <= rest), [c for c, f, r in zip(cases, first, rest) if f > r]


def test_a_ride_that_never_moves_is_unexcited_in_every_pipeline():
    # A step the vehicle does not reach within the ride (2 s at 20 km/h covers 11 m) and a
    # profile that stays flat: nothing moves, so nothing is measured. Every pipeline reports the
    # same status, and no metric or margin reads as a result (crest factor 0/0 included).
    from ambujax import design as D

    params = P.Params()
    flat = R.SampledProfile([0.0, 30.0], [[0.05, -0.02], [0.05, -0.02]])
    tr = S.simulate(params, flat, Skyhook(2000.0), speed=SPEED, duration=2.0)
    assert int(tr.status) == S.STATUS_UNEXCITED
    assert int(S.ride_status(tr)) == S.STATUS_UNEXCITED
    assert all(np.isnan(float(v)) for v in S.ride_metrics(tr).values())
    out = D.ride_outputs(tr, params)
    assert int(out["status"]) == S.STATUS_UNEXCITED
    assert all(np.isnan(float(v)) for k, v in out.items() if k != "status")
    metrics = S.simulate(params, flat, Skyhook(2000.0), speed=SPEED, duration=2.0,
                         save="metrics")
    assert all(np.isnan(float(v)) for v in metrics.values())
    assert "nothing to measure" in S.status_message(S.STATUS_UNEXCITED)
    assert S.status_word(S.STATUS_UNEXCITED) == "unexcited"

    # Under jit(vmap), one batch: the step reached at 1 m rides, the one at 50 m does not.
    @jax.jit
    def statuses(start):
        tr = S.simulate(params, R.Step(start=start), Skyhook(2000.0), speed=SPEED, duration=2.0)
        out = D.ride_outputs(tr, params)
        return tr.status, S.ride_status(tr), out["status"], out["a_w"], out["margin_stroke"]

    code, status, out_status, a_w, margin = jax.vmap(statuses)(jnp.array([1.0, 50.0]))
    np.testing.assert_array_equal(code, [S.STATUS_OK, S.STATUS_UNEXCITED])
    np.testing.assert_array_equal(status, code)
    np.testing.assert_array_equal(out_status, code)
    assert float(a_w[0]) > 0 and np.isnan(float(a_w[1]))
    assert np.isfinite(float(margin[0])) and np.isnan(float(margin[1]))
    # A load change on the flat moves the compartment: a ride with something to measure.
    change = S.LoadChange.table5(0.5, params)
    tr = S.simulate(params, flat, Skyhook(2000.0), speed=SPEED, duration=2.0, load_change=change)
    assert int(S.ride_status(tr)) == S.STATUS_OK and float(S.ride_metrics(tr)["a_w"]) > 0
