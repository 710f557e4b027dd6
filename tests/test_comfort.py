"""Tests of ambujax.comfort: ISO 2631-1 weightings against the standard's tables, metrics against
closed forms, comfort classes, and jit/vmap/grad behaviour."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ambujax import comfort

# --------------------------------------------------------------------------------------------
# Reference tables
# --------------------------------------------------------------------------------------------

# Nominal one-third-octave band centre frequencies (Hz), 0.5 Hz … 80 Hz, and the exact ones,
# 10^(n/10) for band numbers n = -3 … 19.
NOMINAL = [0.5, 0.63, 0.8, 1.0, 1.25, 1.6, 2.0, 2.5, 3.15, 4.0, 5.0, 6.3, 8.0, 10.0, 12.5, 16.0,
           20.0, 25.0, 31.5, 40.0, 50.0, 63.0, 80.0]
EXACT = [10.0 ** (n / 10) for n in range(-3, 20)]

# ISO 2631-1:1997 Table 3 (principal weightings Wk, Wd, Wf) and Table 4 (additional weightings
# Wc, We, Wj): weighting factors × 1000 at the *nominal* band centre frequencies above.
# Transcribed from the standard's tables as reproduced in a public GitHub file (class
# `ISO2631Analyzer`, "Exact frequency weightings from ISO 2631-1 Tables 3 and 4").
# Two entries of that transcription are not used:
# - Wd at 10 Hz is printed there as 212; the ISO 8041-style table of
#   laghbani/Road-Condition-Analysis-Tool-V2 (iso_weighting.py, below) gives 0.2020 at 10 Hz,
#   where nominal and exact frequencies coincide, so 202 is used here.
# - Wj at 4 Hz is printed there as 528 (between 524 at 3.15 Hz and 793 at 5 Hz); no second
#   source for it was found, so that band is left out (None) rather than filled in.
TABLE_NOMINAL = {
    "Wk": [418, 459, 477, 482, 484, 494, 531, 631, 804, 967, 1039, 1054, 1036, 988, 902, 768,
           636, 513, 405, 314, 246, 186, 132],
    "Wd": [853, 944, 992, 1011, 1008, 968, 890, 776, 642, 512, 409, 323, 253, 202, 161, 125,
           100, 80.0, 63.2, 49.4, 38.8, 29.5, 21.1],
    "Wc": [843, 929, 972, 991, 1000, 1007, 1012, 1017, 1022, 1024, 1013, 974, 891, 776, 647,
           512, 409, 325, 256, 199, 156, 118, 84.4],
    "We": [862, 939, 941, 880, 772, 632, 512, 409, 323, 253, 202, 160, 125, 100, 80.1, 62.5,
           50.0, 39.9, 31.6, 24.7, 19.4, 14.8, 10.5],
    "Wj": [417, 458, 478, 484, 485, 483, 482, 489, 524, None, 793, 946, 1017, 1030, 1026, 1018,
           1012, 1007, 1001, 991, 972, 931, 843],
}

# ISO 2631-1:1997 Table 3, Wf (motion sickness), × 1000, nominal frequencies 0.02 … 4 Hz
# (same transcription as above).
WF_NOMINAL = [0.02, 0.025, 0.0315, 0.04, 0.05, 0.063, 0.08, 0.1, 0.125, 0.16, 0.2, 0.25, 0.315,
              0.4, 0.5, 0.63, 0.8, 1.0, 1.25, 1.6, 2.0, 2.5, 3.15, 4.0]
WF_TABLE = [24.2, 37.7, 59.7, 97.1, 157, 267, 461, 695, 895, 1006, 992, 854, 619, 384, 224, 116,
            53.0, 23.5, 9.98, 3.77, 1.55, 0.64, 0.25, 0.097]

# Wk and Wd factors of laghbani/Road-Condition-Analysis-Tool-V2, iso_weighting.py
# (commit 14207309, "ISO 2631-1 and VDI 2057" table), 0.5 … 80 Hz. The rows are labelled with
# nominal frequencies, but the values are those at the *exact* frequencies 10^(n/10) (ISO 8041
# Annex B style): e.g. Wk 16 Hz is 0.774 there against 0.768 in ISO 2631-1 Table 3, and
# |Wk(15.85 Hz)| = 0.774. They are therefore checked at EXACT.
TABLE_EXACT = {
    "Wk": [0.419, 0.459, 0.477, 0.482, 0.485, 0.493, 0.531, 0.633, 0.807, 0.965, 1.039, 1.054,
           1.037, 0.988, 0.899, 0.774, 0.637, 0.510, 0.403, 0.316, 0.245, 0.186, 0.134],
    "Wd": [0.854, 0.944, 0.991, 1.011, 1.007, 0.971, 0.891, 0.773, 0.640, 0.514, 0.408, 0.323,
           0.255, 0.202, 0.160, 0.127, 0.100, 0.0796, 0.0630, 0.0496, 0.0387, 0.0295, 0.0213],
}

# Value of the weighting at the ISO 8041 reference frequency 100 rad/s (15.915 Hz), as listed
# by ZETLAB ("Frequency weighting functions" product page, zetlab.com), 4 significant figures.
REFERENCE_100_RAD_S = {"Wc": 0.5145, "Wd": 0.1261, "We": 0.06287, "Wj": 1.019}


def _abs_response(name, f):
    return np.abs(np.asarray(comfort.weighting_response(name, np.asarray(f, dtype=float))))


# --------------------------------------------------------------------------------------------
# Weightings
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(TABLE_NOMINAL))
def test_weighting_matches_iso2631_tables_at_nominal_frequencies(name):
    table = TABLE_NOMINAL[name]
    pairs = [(f, v / 1000.0) for f, v in zip(NOMINAL, table) if v is not None]
    f, expected = map(np.array, zip(*pairs))
    got = _abs_response(name, f)
    np.testing.assert_allclose(got, expected, rtol=0.01)


def test_wf_matches_iso2631_table3():
    got = _abs_response("Wf", WF_NOMINAL)
    np.testing.assert_allclose(got, np.array(WF_TABLE) / 1000.0, rtol=0.01)


@pytest.mark.parametrize("name", sorted(TABLE_EXACT))
def test_weighting_matches_exact_frequency_table(name):
    got = _abs_response(name, EXACT)
    np.testing.assert_allclose(got, TABLE_EXACT[name], rtol=0.01)


@pytest.mark.parametrize("name", sorted(REFERENCE_100_RAD_S))
def test_weighting_at_iso8041_reference_frequency(name):
    got = _abs_response(name, [100.0 / (2 * math.pi)])[0]
    # 4 significant figures: half a unit in the last place is at most 5e-4 relative (Wj).
    assert got == pytest.approx(REFERENCE_100_RAD_S[name], rel=6e-4)


def test_wk_upward_step_levels():
    # Wk's upward step brings it from ≈ 0.48 (1–2 Hz) to ≈ 1.0 (5–8 Hz) (ISO 2631-1 Table 3).
    assert np.all(np.abs(_abs_response("Wk", [1.0, 1.25, 1.6]) - 0.485) < 0.01)
    assert np.all(np.abs(_abs_response("Wk", [5.0, 6.3, 8.0]) - 1.04) < 0.02)


def test_weighting_response_keeps_shape_and_is_complex():
    f = np.linspace(0.5, 50.0, 12).reshape(3, 4)
    h = comfort.weighting_response("Wk", f)
    assert h.shape == (3, 4)
    assert jnp.iscomplexobj(h)


def test_weightings_records():
    assert {"Wk", "Wd", "We", "Wj", "Wc"} <= set(comfort.WEIGHTINGS)
    wk = comfort.WEIGHTINGS["Wk"]
    assert (wk.f1, wk.f2, wk.f3, wk.f4, wk.Q4) == (0.4, 100.0, 12.5, 12.5, 0.63)
    assert (wk.f5, wk.Q5, wk.f6, wk.Q6, wk.K) == (2.37, 0.91, 3.35, 0.91, 1.0)
    with pytest.raises(AttributeError):
        wk.f1 = 1.0  # frozen
    with pytest.raises(TypeError):
        comfort.WEIGHTINGS["Wx"] = wk  # read-only mapping


@pytest.mark.parametrize("name", sorted(comfort.WEIGHTINGS))
def test_state_space_matches_response(name):
    a, b, c, d = (np.asarray(m) for m in comfort.weighting_state_space(name))
    n = a.shape[0]
    assert a.shape == (n, n) and b.shape == (n, 1) and c.shape == (1, n) and d.shape == (1, 1)
    assert d[0, 0] == 0.0  # every standard weighting is strictly proper (low-pass band limit)
    assert np.all(np.linalg.eigvals(a).real < 0)
    f = np.logspace(-2, 3, 101)
    h_ss = np.array([(c @ np.linalg.solve(2j * np.pi * fi * np.eye(n) - a, b))[0, 0] for fi in f])
    h_ss = h_ss + d[0, 0]
    h = np.asarray(comfort.weighting_response(name, f))
    np.testing.assert_allclose(h_ss, h, rtol=1e-9)


def test_state_space_dtype():
    mats = comfort.weighting_state_space("Wj", dtype=jnp.float32)
    assert all(m.dtype == jnp.float32 for m in mats)


@pytest.mark.parametrize(
    "call",
    [
        lambda: comfort.weighting_response("Wz", 1.0),
        lambda: comfort.weighting_state_space("wk"),
        lambda: comfort.weight(jnp.zeros(10), 1e-3, "Wb"),
    ],
)
def test_unknown_weighting_name(call):
    with pytest.raises(ValueError, match=r"Unknown frequency weighting .*valid names are: .*Wk"):
        call()


# --------------------------------------------------------------------------------------------
# Filtering
# --------------------------------------------------------------------------------------------

DT = 1e-3  # 1 kHz


def test_weighted_rms_of_sines():
    # Steady-state a_w of A sin(2πft) is A |W(f)| / √2. Discard 6 s of filter transient (the
    # slowest pole pair, 0.4 Hz with Q = 1/√2, decays as exp(-1.78 t)), then average over 4 s,
    # a whole number of periods of every frequency. All frequencies are filtered at once as
    # trailing channels.
    amp = 0.7
    freqs = np.array([1.0, 2.5, 4.0, 8.0, 12.5, 20.0])
    t = np.arange(10_000) * DT
    sig = amp * np.sin(2 * np.pi * t[:, None] * freqs[None, :])
    for name in ("Wk", "Wj"):
        y = comfort.weight(sig, DT, name)
        assert y.shape == sig.shape
        got = np.asarray(comfort.rms(y[6000:]))
        expected = amp * _abs_response(name, freqs) / math.sqrt(2)
        np.testing.assert_allclose(got, expected, rtol=0.01)


def test_weight_1d_equals_trailing_channels():
    rng = np.random.default_rng(0)
    sig = rng.standard_normal((500, 2, 3))
    y = comfort.weight(sig, DT, "Wd")
    assert y.shape == sig.shape
    y01 = comfort.weight(sig[:, 0, 1], DT, "Wd")
    np.testing.assert_allclose(y[:, 0, 1], y01, rtol=1e-12, atol=1e-14)


def test_weight_is_exact_for_piecewise_linear_input():
    # For a ramp the FOH discretization is exact: compare with the continuous ramp response
    # C A^-2 (e^{At} - I - A t) B·slope obtained from the state-space matrices by expm.
    import scipy.linalg

    a, b, c, _ = (np.asarray(m) for m in comfort.weighting_state_space("We"))
    slope = 2.0
    n_steps = 300
    t_end = n_steps * 0.01
    sig = slope * np.arange(n_steps + 1) * 0.01
    y = np.asarray(comfort.weight(sig, 0.01, "We"))[-1]
    ainv = np.linalg.inv(a)
    x = ainv @ ainv @ (scipy.linalg.expm(a * t_end) - np.eye(a.shape[0]) - a * t_end) @ b
    assert y == pytest.approx(float((c @ x)[0, 0]) * slope, rel=1e-8)


def test_weight_zero_state_start():
    y = comfort.weight(jnp.ones(50), DT, "Wk")
    assert y[0] == 0.0  # zero initial state and D = 0


# --------------------------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------------------------


def _sine(amp, freq, duration, dt=DT):
    t = np.arange(int(round(duration / dt))) * dt
    return amp * np.sin(2 * np.pi * freq * t)


def test_vdv_of_sine():
    # ∫_0^T (A sin ωt)^4 dt = 3 A^4 T / 8 over whole periods; the rectangle sum of sin^4 over
    # whole periods with > 4 samples per period is exact.
    amp, freq, duration = 2.0, 5.0, 3.0
    a = _sine(amp, freq, duration)
    assert comfort.vdv(a, DT) == pytest.approx(amp * (3 * duration / 8) ** 0.25, rel=1e-10)


def test_rms_and_crest_factor_of_sine():
    a = _sine(1.5, 5.0, 2.0)  # 200 samples a period: the peak is sampled
    assert comfort.rms(a) == pytest.approx(1.5 / math.sqrt(2), rel=1e-12)
    assert comfort.crest_factor(a) == pytest.approx(math.sqrt(2), rel=1e-9)


def test_running_rms_of_steady_sine():
    amp, tau = 0.9, 1.0
    a = _sine(amp, 5.0, 3.0)
    r = np.asarray(comfort.running_rms(a, DT, tau))
    assert r.shape == a.shape
    m = int(round(tau / DT))
    # Once the window is full (t ≥ τ) it covers whole periods: exactly A/√2.
    np.testing.assert_allclose(r[m - 1:], amp / math.sqrt(2), rtol=1e-10)
    assert np.all(r[: m - 1] < amp / math.sqrt(2) + 1e-12)


def test_running_rms_start_of_record():
    # Documented choice: before one window has elapsed, the signal is taken as zero before the
    # first sample and the sum is divided by the full window: for a constant c the running
    # r.m.s. at sample k < m is c √((k+1)/m).
    c, tau, dt = 2.0, 0.1, 0.01
    r = np.asarray(comfort.running_rms(np.full(30, c), dt, tau))
    m = 10
    k = np.arange(30)
    np.testing.assert_allclose(r, c * np.sqrt(np.minimum(k + 1, m) / m), rtol=1e-12)


@pytest.mark.parametrize("n, m", [(50, 7), (49, 7), (5, 7), (2000, 100)])
def test_running_rms_is_the_sliding_window(n, m):
    """Against the window summed directly, sample by sample (numpy): a window that divides the
    record and one that does not, one longer than the record; a record loud at first and 1e-6
    as loud later (the blocked sums' cancellation costs the quiet windows an absolute error of
    the loud windows' rounding, about 1e-11 of their r.m.s. of ~1, not a relative one); the
    reverse-mode gradient of the MTVV against the direct sum's; a NaN stays NaN."""
    rng = np.random.default_rng(n + m)
    a = rng.standard_normal(n) * np.where(np.arange(n) < n // 2, 1.0, 1e-6)
    dt = 1e-3
    sq = a * a
    want = np.sqrt(np.array([sq[max(0, k - m + 1):k + 1].sum() for k in range(n)]) / m)
    got = np.asarray(comfort.running_rms(a, dt, m * dt))
    late = np.arange(n) >= n // 2 + m - 1  # windows of the quiet part only
    np.testing.assert_allclose(got[~late], want[~late], rtol=1e-12)
    np.testing.assert_allclose(got[late], want[late], rtol=0, atol=1e-10)

    def direct(x):  # every window summed on its own: a full convolution with m ones
        s2 = jnp.convolve(x * x, jnp.ones(m, x.dtype))[:n]
        return jnp.max(jnp.sqrt(s2 / m))

    g = jax.grad(lambda x: comfort.mtvv(x, dt, m * dt))(jnp.asarray(a))
    np.testing.assert_allclose(g, jax.grad(direct)(jnp.asarray(a)), rtol=1e-9, atol=1e-12)
    bad = np.asarray(comfort.running_rms(np.where(np.arange(n) == n // 3, np.nan, a), dt, m * dt))
    assert np.isnan(bad[n // 3]) and not np.isnan(bad[: n // 3]).any()


def test_running_rms_trailing_axes_and_bad_window():
    a = np.random.default_rng(1).standard_normal((200, 3))
    r = comfort.running_rms(a, DT, 0.05)
    np.testing.assert_allclose(r[:, 2], comfort.running_rms(a[:, 2], DT, 0.05), rtol=1e-12)
    with pytest.raises(ValueError, match="shorter than one sample"):
        comfort.running_rms(a, DT, 1e-4)


def test_mtvv():
    a = _sine(0.9, 5.0, 3.0)
    assert comfort.mtvv(a, DT) == pytest.approx(0.9 / math.sqrt(2), rel=1e-10)
    rng = np.random.default_rng(2)
    noise = comfort.weight(rng.standard_normal(4000), DT, "Wk")
    # A transient burst: MTVV exceeds the overall r.m.s.
    burst = noise.at[2000:2300].multiply(5.0)
    assert comfort.mtvv(noise, DT) >= comfort.rms(noise)
    assert comfort.mtvv(burst, DT) > 1.5 * comfort.rms(burst)


def test_total_value():
    assert comfort.total_value([3.0, 4.0]) == pytest.approx(5.0)
    got = comfort.total_value(jnp.array([0.3, 0.2, 0.5]), k=[1.4, 1.4, 1.0])
    assert got == pytest.approx(math.sqrt((1.4 * 0.3) ** 2 + (1.4 * 0.2) ** 2 + 0.5**2))
    comps = jnp.array([[1.0, 2.0], [2.0, 0.0]])  # 2 axes × 2 cases
    np.testing.assert_allclose(comfort.total_value(comps, k=2.0), [2 * math.sqrt(5), 4.0])
    with pytest.raises(ValueError, match="one factor per component"):
        comfort.total_value([1.0, 2.0, 3.0], k=[1.0, 1.0])


def test_metric_gradients_are_finite_at_zero_signal():
    zeros = jnp.zeros(100)
    for f in (comfort.rms, lambda a: comfort.vdv(a, DT), lambda a: comfort.mtvv(a, DT, 0.02)):
        g = jax.grad(f)(zeros)
        assert np.all(np.isfinite(np.asarray(g)))


# --------------------------------------------------------------------------------------------
# Comfort classes
# --------------------------------------------------------------------------------------------

LABELS = comfort.COMFORT_CLASSES


def test_comfort_class_labels_in_order():
    assert LABELS == ("not uncomfortable", "a little uncomfortable", "fairly uncomfortable",
                      "uncomfortable", "very uncomfortable", "extremely uncomfortable")


@pytest.mark.parametrize(
    "value, label",
    [
        (0.0, 0), (0.3149, 0), (0.315, 1),
        (math.sqrt(0.5 * 0.63) - 1e-9, 1), (math.sqrt(0.5 * 0.63), 2),
        (math.sqrt(0.8) - 1e-9, 2), (math.sqrt(0.8), 3),
        (math.sqrt(2.0) - 1e-9, 3), (math.sqrt(2.0), 4),
        (math.sqrt(5.0) - 1e-9, 4), (math.sqrt(5.0), 5), (12.0, 5),
    ],
)
def test_comfort_class_cuts_at_geometric_means(value, label):
    assert comfort.comfort_class(value) == LABELS[label]


@pytest.mark.parametrize(
    "value, labels",
    [
        (0.2, (0,)), (0.315, (1,)), (0.4, (1,)), (0.5, (1, 2)), (0.63, (1, 2)), (0.7, (2,)),
        (0.8, (2, 3)), (1.0, (2, 3)), (1.1, (3,)), (1.25, (3, 4)), (1.6, (3, 4)), (1.8, (4,)),
        (2.0, (4,)), (2.2, (4, 5)), (2.5, (4, 5)), (3.0, (5,)),
    ],
)
def test_comfort_classes_overlaps(value, labels):
    assert comfort.comfort_classes(value) == tuple(LABELS[i] for i in labels)


def test_comfort_class_is_one_of_comfort_classes():
    for value in np.linspace(0.0, 4.0, 401):
        assert comfort.comfort_class(value) in comfort.comfort_classes(value)


def test_comfort_class_accepts_arrays_and_numpy_scalars():
    assert comfort.comfort_class(jnp.asarray(0.9)) == "uncomfortable"
    assert comfort.comfort_classes(np.float32(0.2)) == ("not uncomfortable",)


@pytest.mark.parametrize("func", [comfort.comfort_class, comfort.comfort_classes])
def test_comfort_class_bad_input(func):
    with pytest.raises(ValueError, match="negative"):
        func(-0.1)
    with pytest.raises(ValueError, match="NaN"):
        func(float("nan"))
    with pytest.raises(ValueError, match="infinite"):
        func(math.inf)
    with pytest.raises(ValueError, match="not a number"):
        func("fast")


# --------------------------------------------------------------------------------------------
# jit / vmap / grad
# --------------------------------------------------------------------------------------------

T_GRAD = np.arange(1500) * DT


def _aw_of_sine(gain, freq):
    signal = jnp.sin(2 * jnp.pi * freq * T_GRAD)
    return comfort.rms(comfort.weight(signal * gain, DT, "Wk"))


def _central_difference(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


def test_grad_wrt_gain_matches_finite_difference():
    gain, freq = 0.8, 3.0
    g = jax.grad(_aw_of_sine, argnums=0)(gain, freq)
    fd = _central_difference(lambda x: _aw_of_sine(x, freq), gain, 1e-5)
    assert g == pytest.approx(float(fd), rel=1e-6)
    assert g == pytest.approx(float(_aw_of_sine(1.0, freq)), rel=1e-9)  # a_w is linear in gain


def test_grad_wrt_frequency_matches_finite_difference():
    gain, freq = 0.8, 3.0
    g = jax.grad(_aw_of_sine, argnums=1)(gain, freq)
    fd = _central_difference(lambda x: _aw_of_sine(gain, x), freq, 1e-5)
    assert abs(float(g)) > 1e-3  # not trivially zero
    assert g == pytest.approx(float(fd), rel=1e-6)


def test_grad_of_mtvv_and_vdv_match_finite_difference():
    def metrics(gain):
        y = comfort.weight(gain * jnp.sin(2 * jnp.pi * 2.0 * T_GRAD) ** 3, DT, "Wj")
        return comfort.mtvv(y, DT, 0.5) + comfort.vdv(y, DT) + comfort.crest_factor(y)

    g = jax.grad(metrics)(1.3)
    fd = _central_difference(metrics, 1.3, 1e-5)
    assert g == pytest.approx(float(fd), rel=1e-6)


def test_grad_under_jit():
    # Reverse mode inside jit (as in the simulator's objective): the running r.m.s. must use a
    # transposable windowed sum there too.
    a = jnp.asarray(_sine(1.0, 3.0, 0.5))

    def objective(g):
        y = g * a
        return comfort.mtvv(y, DT, 0.1) + comfort.running_rms(y, DT, 0.1)[-1] + comfort.rms(y)

    g = jax.jit(jax.grad(objective))(2.0)
    assert g == pytest.approx(float(objective(1.0)), rel=1e-9)  # objective is linear in g


def test_jit_equals_eager():
    sig = jnp.asarray(_sine(1.0, 7.0, 1.0))
    eager = comfort.weight(sig, DT, "Wk")
    jitted = jax.jit(comfort.weight, static_argnames="name")(sig, DT, name="Wk")
    np.testing.assert_allclose(jitted, eager, rtol=1e-12, atol=1e-15)
    f = jax.jit(lambda a: (comfort.mtvv(a, DT), comfort.vdv(a, DT), comfort.crest_factor(a)))
    for x, y in zip(f(eager), (comfort.mtvv(eager, DT), comfort.vdv(eager, DT),
                               comfort.crest_factor(eager))):
        assert x == pytest.approx(float(y), rel=1e-12)


def test_running_rms_needs_concrete_dt_under_jit():
    with pytest.raises(TypeError, match="concrete"):
        jax.jit(comfort.running_rms)(jnp.ones(10), 0.1)


def test_vmap_equals_loop():
    rng = np.random.default_rng(3)
    batch = jnp.asarray(rng.standard_normal((4, 800)))

    def pipeline(s):
        y = comfort.weight(s, DT, "Wk")
        return y, comfort.rms(y), comfort.mtvv(y, DT, 0.25), comfort.vdv(y, DT)

    vmapped = jax.vmap(pipeline)(batch)
    single = jax.jit(pipeline)  # one compilation for the loop
    for i in range(batch.shape[0]):
        looped = single(batch[i])
        for v, l in zip(vmapped, looped):
            np.testing.assert_allclose(v[i], l, rtol=1e-12, atol=1e-15)


def test_vmap_of_grad_equals_grad_per_element():
    gains = jnp.array([0.5, 1.0, 2.0])
    grad = jax.grad(_aw_of_sine)
    g_vmapped = jax.vmap(grad, in_axes=(0, None))(gains, 3.0)
    single = jax.jit(grad)  # one compilation for the loop
    g_loop = [single(g, 3.0) for g in gains]
    np.testing.assert_allclose(g_vmapped, g_loop, rtol=1e-12)


def test_weight_keeps_float32():
    y = comfort.weight(jnp.ones(20, jnp.float32), DT, "Wk")
    assert y.dtype == jnp.float32
