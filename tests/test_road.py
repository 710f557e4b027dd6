"""Tests of ambujax.road: step, Watt hump, ISO 8608 random road, sampled/CSV profiles,
wheel inputs, text specs, validation, and jit/vmap/grad behaviour.

Reference values come from the standards and the geometry (ISO 8608 class levels, the circular
arc of the Watt hump, the axle delay wheelbase/speed), never from the code under test.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal

from ambujax.road import (
    ISO8608,
    RUN_IN,
    Composite,
    Road,
    SampledProfile,
    Step,
    WattHump,
    iso8608_class_level,
    isotropic_coherence,
    load_profile_csv,
    parse_road,
    run_in_window,
    wheel_inputs,
    with_track,
)

# ISO 8608 values (the standard), written here independently of the module.
N0 = 0.1  # cycles/m
CLASS_C = 256e-6  # m^3, geometric mean of class C


def iso_psd(n, g0=CLASS_C, w=2.0):
    return g0 * (n / N0) ** (-w)


def central_difference(f, x, rel=1e-6):
    h = rel * max(abs(x), 1.0)
    return (f(x + h) - f(x - h)) / (2 * h)


# -------------------------------------------------------------------------------------------
# Watt hump
# -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("length,height,start", [(3.7, 0.1, 1.0), (4.0, 0.075, 0.0)])
def test_watt_hump_shape(length, height, start):
    hump = WattHump(length=length, height=height, start=start)
    z = np.asarray(hump.profile(jnp.array([start + length / 2, start, start + length])))
    assert z[0, 0] == pytest.approx(height, abs=1e-12)  # crest at L/2
    assert np.all(np.abs(z[1:]) < 1e-12)  # zero at both ends
    before = np.linspace(start - 5, start - 1e-6, 50)
    after = np.linspace(start + length + 1e-6, start + 20, 50)
    outside = np.concatenate([before, after])
    assert np.all(np.asarray(hump.profile(outside)) == 0.0)
    inside = np.linspace(start + 1e-3, start + length - 1e-3, 101)
    zin = np.asarray(hump.profile(inside))
    assert np.all(zin > 0) and np.all(zin <= height + 1e-15)
    # Symmetric about the crest.
    np.testing.assert_allclose(zin, zin[::-1], atol=1e-12)


def test_watt_hump_is_a_circular_arc_of_radius_17_16():
    hump = WattHump()  # defaults: 3.7 m long, 0.1 m high
    xc, h = 1.0 + 3.7 / 2, 0.1
    s = np.linspace(1.0 + 0.05, 1.0 + 3.7 - 0.05, 41)
    s = s[np.abs(s - xc) > 0.2]
    z = np.asarray(hump.profile(s))[:, 0]
    # The circle through the crest (xc, h) with centre on x = xc, through (s, z):
    radius = ((s - xc) ** 2 + (h - z) ** 2) / (2 * (h - z))
    np.testing.assert_allclose(radius, 17.16, atol=0.01)
    assert float(hump.radius) == pytest.approx(17.16, abs=0.01)


def test_watt_hump_is_continuous():
    hump = WattHump()
    ds = 1e-4
    s = np.arange(0.0, 6.0, ds)
    z = np.asarray(hump.profile(s))[:, 0]
    # Steepest slope of the arc is at its ends: (L/2) / sqrt(R^2 - L^2/4) ~ 0.108.
    assert np.max(np.abs(np.diff(z))) < 0.12 * ds


def test_watt_hump_left_right_equal_and_shape():
    s = jnp.linspace(0, 5, 12).reshape(3, 4)
    z = WattHump().profile(s)
    assert z.shape == (3, 4, 2)
    np.testing.assert_array_equal(z[..., 0], z[..., 1])


# -------------------------------------------------------------------------------------------
# Step
# -------------------------------------------------------------------------------------------


def test_ideal_step():
    step = Step(height=0.05, start=1.0)
    z = np.asarray(step.profile(np.array([-3.0, 0.0, 0.999, 1.0, 1.001, 50.0])))
    np.testing.assert_array_equal(z[:, 0], [0, 0, 0, 0.05, 0.05, 0.05])
    np.testing.assert_array_equal(z[:, 0], z[:, 1])


def test_ramped_step_and_step_down():
    step = Step(height=0.08, start=2.0, ramp=0.1)
    z = np.asarray(step.profile(np.array([1.99, 2.0, 2.05, 2.1, 3.0])))[:, 0]
    np.testing.assert_allclose(z, [0.0, 0.0, 0.04, 0.08, 0.08], atol=1e-15)
    down = Step(height=-0.03, start=0.0, ramp=0.2)
    z_down = np.asarray(down.profile(np.array([0.1, 1.0])))[:, 1]
    np.testing.assert_allclose(z_down, [-0.015, -0.03])


# -------------------------------------------------------------------------------------------
# ISO 8608
# -------------------------------------------------------------------------------------------


def test_class_levels_are_the_iso_geometric_means():
    levels = [16e-6, 64e-6, 256e-6, 1024e-6, 4096e-6, 16384e-6, 65536e-6, 262144e-6]  # m^3
    expected = dict(zip("ABCDEFGH", levels))
    for cls, value in expected.items():
        assert iso8608_class_level(cls) == pytest.approx(value, rel=1e-15)
        assert iso8608_class_level(cls.lower()) == pytest.approx(value, rel=1e-15)
    with pytest.raises(ValueError, match=r"road class 'Z'.*A, B, C, D, E, F, G, H"):
        iso8608_class_level("Z")
    assert float(ISO8608(road_class="E").g_d_n0) == pytest.approx(4096e-6)


def _grid_samples(road):
    """The stationary road (no run-in) at its grid points over one period."""
    x, z = road.grid()
    return np.asarray(x), np.asarray(z)


def test_iso8608_psd_matches_class_c_welch():
    seeds = jnp.arange(8)
    length, n_points = 2048.0, 2**16
    z = jax.vmap(lambda seed: ISO8608("C", seed=seed).grid()[1])(seeds)  # (8, N, 2)
    z = np.asarray(z)
    fs = n_points / length  # samples per m
    estimates = []
    for i in range(len(seeds)):
        for track in range(2):
            f, p = scipy.signal.welch(z[i, :, track], fs=fs, nperseg=8192)
            estimates.append(p)
    p_mean = np.mean(estimates, axis=0)
    edges = np.geomspace(0.05, 2.0, 9)  # log-spaced bands over 0.05-2 cycles/m
    for lo, hi in zip(edges[:-1], edges[1:]):
        band = (f >= lo) & (f < hi)
        assert band.sum() >= 3
        ratio = p_mean[band].mean() / iso_psd(f[band]).mean()
        assert 0.8 <= ratio <= 1.2, (lo, hi, ratio)


def test_iso8608_variance_and_exact_harmonic_amplitudes():
    length, n_points, n_max = 2048.0, 2**16, 10.0
    k = np.arange(1, int(n_max * length) + 1)
    target_var = np.sum(iso_psd(k / length) / length)  # sum G_d(n_k) dn
    for coherence in ("isotropic", "independent", "identical", 1.5):
        road = ISO8608("C", seed=4, coherence=coherence, n_min=None, n_max=n_max)
        _, z = _grid_samples(road)
        np.testing.assert_allclose(np.var(z, axis=0), target_var, rtol=1e-9)
        # Periodogram over one whole period: one-sided G_d at each harmonic, exactly.
        spec = np.fft.rfft(z, axis=0) / n_points
        one_sided = 2 * np.abs(spec) ** 2 * length
        kk = np.arange(spec.shape[0])
        inband = (kk >= 1) & (kk <= n_max * length)
        expected = iso_psd(kk[inband] / length)
        for track in range(2):
            np.testing.assert_allclose(one_sided[inband, track], expected, rtol=1e-8)
            assert np.all(one_sided[~inband, track] < 1e-20 * expected.max())


def test_iso8608_band_limits():
    road = ISO8608("C", seed=1, length=512.0, n_points=2**14, n_min=0.2, n_max=1.0)
    _, z = _grid_samples(road)
    spec = np.abs(np.fft.rfft(z[:, 0]))
    n = np.arange(spec.size) / 512.0
    inband = (n >= 0.2 - 1e-12) & (n <= 1.0 + 1e-12)
    assert spec[~inband].max() < 1e-10 * spec[inband].min()


def test_iso8608_seeds_and_reproducibility():
    s = np.linspace(-100.0, 900.0, 4001)
    a = np.asarray(ISO8608("C", seed=0).profile(s))
    b = np.asarray(ISO8608("C", seed=1).profile(s))
    a_again = np.asarray(jax.jit(lambda r: r.profile(s))(ISO8608("C", seed=0)))
    np.testing.assert_allclose(a, a_again, rtol=0, atol=1e-15)
    assert np.sqrt(np.mean((a - b) ** 2)) > 0.5 * np.std(a)
    # Periodic beyond the run-in: one period on, the same road.
    road = ISO8608("C", seed=0, length=512.0, n_points=2**14)
    ahead = s[s >= float(road.run_in)]
    np.testing.assert_allclose(road.profile(ahead + 512.0), road.profile(ahead), atol=1e-12)


def test_iso8608_track_models():
    s = np.arange(2**16) * (2048.0 / 2**16)
    identical = np.asarray(ISO8608("C", seed=3, coherence="identical").profile(s))
    np.testing.assert_array_equal(identical[:, 0], identical[:, 1])
    # With n_min = 0.1 cycles/m about a thousand harmonics carry the variance, so the sample
    # correlation of independent tracks is ~N(0, 0.03): 0.15 is a 5-sigma bound.
    independent = np.asarray(
        ISO8608("C", seed=3, n_min=0.1, coherence="independent").profile(s))
    assert abs(np.corrcoef(independent[:, 0], independent[:, 1])[0, 1]) < 0.15
    # The left track does not depend on the coherence model.
    for coherence in (2.0, "isotropic", "independent"):
        left = np.asarray(ISO8608("C", seed=3, coherence=coherence).profile(s))[:, 0]
        np.testing.assert_allclose(left, identical[:, 0], atol=1e-15)


def test_iso8608_coherence_model():
    kappa = 2.0  # m; magnitude-squared coherence exp(-kappa n)
    # One long realization (16 km), not several short ones end to end: the jumps at the joints
    # would add a broadband, highly coherent f^-2 component and bias the estimate upward.
    length, n_points = 16384.0, 2**19
    s = np.arange(n_points) * (length / n_points)
    road = ISO8608("C", seed=0, coherence=kappa, length=length, n_points=n_points)
    z = np.asarray(road.profile(s))
    f, msc = scipy.signal.coherence(z[:, 0], z[:, 1], fs=n_points / length, nperseg=4096)
    edges = np.geomspace(0.05, 2.0, 7)
    for lo, hi in zip(edges[:-1], edges[1:]):
        band = (f >= lo) & (f < hi)
        expected = np.exp(-kappa * f[band]).mean()
        # Loose (0.05, observed errors ~0.02): the phase perturbations of one realization are a
        # finite random sample (each Welch bin averages a few hundred harmonics, so |mean|^2 is
        # biased up by ~(1 - g^2)/M), and Hann leakage mixes neighbouring frequencies where g^2
        # differs. Reading kappa as an amplitude coherence instead would miss by up to 0.25.
        assert abs(msc[band].mean() - expected) < 0.05, (lo, hi, msc[band].mean(), expected)
    s = s[: 2**16]
    independent = np.asarray(ISO8608("C", seed=0, coherence="independent").profile(s))
    f, msc0 = scipy.signal.coherence(independent[:, 0], independent[:, 1], fs=32.0, nperseg=4096)
    band = (f > 0.05) & (f < 2.0)
    assert msc0[band].mean() < 0.1


def test_iso8608_realize_equals_profile():
    road = ISO8608("C", seed=2, length=256.0, n_points=2**14)
    sampled = road.realize()
    assert isinstance(sampled, SampledProfile)
    s = np.linspace(0.0, 256.0, 3001)
    np.testing.assert_allclose(sampled.profile(s), road.profile(s), atol=1e-12)


# -------------------------------------------------------------------------------------------
# wheel_inputs
# -------------------------------------------------------------------------------------------


def test_wheel_inputs_axle_delay_on_a_step():
    speed, wheelbase = 5.0, 4.0
    t = np.arange(0.0, 2.0, 0.01) + 0.005
    w = np.asarray(wheel_inputs(Step(height=0.05, start=1.0), speed, wheelbase, t))
    assert w.shape == (t.size, 4)
    # Front axle reaches s = 1 m at t = 0.2 s, rear axle at t = (1 + 4) / 5 = 1.0 s.
    np.testing.assert_array_equal(w[:, 0], np.where(t >= 0.2, 0.05, 0.0))
    np.testing.assert_array_equal(w[:, 2], np.where(t >= 1.0, 0.05, 0.0))
    np.testing.assert_array_equal(w[:, 0], w[:, 1])  # full width
    np.testing.assert_array_equal(w[:, 2], w[:, 3])


@pytest.mark.parametrize("road", [WattHump(), ISO8608("C", seed=5)], ids=["watt", "iso"])
def test_wheel_inputs_rear_is_front_delayed(road):
    speed, wheelbase = 16.7, 4.36375
    t = np.linspace(0.0, 3.0, 601)
    w = np.asarray(wheel_inputs(road, speed, wheelbase, t))
    earlier = np.asarray(wheel_inputs(road, speed, wheelbase, t - wheelbase / speed))
    np.testing.assert_allclose(w[:, 2:], earlier[:, :2], atol=1e-10)


def test_wheel_inputs_order_fl_fr_rl_rr():
    x = np.array([-20.0, 20.0])
    road = SampledProfile(x, np.stack([0.01 * x, 0.03 * x], axis=-1))
    speed, wheelbase = 2.0, 3.0
    t = np.linspace(0.0, 4.0, 9)
    w = np.asarray(wheel_inputs(road, speed, wheelbase, t))
    rear = np.maximum(speed * t - wheelbase, 0.0)  # the rear axle starts on the flat behind s = 0
    expected = np.stack([0.01 * speed * t, 0.03 * speed * t, 0.01 * rear, 0.03 * rear], axis=-1)
    np.testing.assert_allclose(w, expected, atol=1e-14)


def test_wheel_inputs_validation():
    t = np.linspace(0, 1, 5)
    with pytest.raises(ValueError,
                       match=r"wheel_inputs\.speed = 0\.0 is out of range; it must be > 0 m/s"):
        wheel_inputs(WattHump(), 0.0, 4.0, t)
    with pytest.raises(ValueError,
                       match=r"wheel_inputs\.wheelbase = -1\.0 is out of range; it must be > 0 m"):
        wheel_inputs(WattHump(), 5.0, -1.0, t)
    with pytest.raises(ValueError, match=r"wheel_inputs\.speed = nan is not finite"):
        wheel_inputs(WattHump(), float("nan"), 4.0, t)


# -------------------------------------------------------------------------------------------
# SampledProfile and CSV
# -------------------------------------------------------------------------------------------


def test_sampled_profile_interpolation_and_hold():
    road = SampledProfile([0.0, 1.0, 3.0], [[0.02, 0.1], [0.2, 0.1], [0.0, -0.1]])
    z = np.asarray(road.profile(np.array([-5.0, 0.5, 2.0, 3.0, 10.0])))
    # Relative to the first sample (0.02, 0.1), flat before it, the last value held after.
    expected = [[0.0, 0.0], [0.09, 0.0], [0.08, -0.1], [-0.02, -0.2], [-0.02, -0.2]]
    np.testing.assert_allclose(z, expected, atol=1e-15)
    # Samples behind the start (x < 0) are not ridden: the road is taken relative to s = 0.
    behind = SampledProfile([-2.0, 2.0, 4.0], [[0.1, 0.0], [0.3, 0.2], [0.3, 0.2]])
    np.testing.assert_allclose(behind.profile(np.array([-1.0, 0.0, 1.0, 2.0, 9.0])),
                               [[0, 0], [0, 0], [0.05, 0.05], [0.1, 0.1], [0.1, 0.1]], atol=1e-15)
    # A profile beginning ahead of the start: flat up to its first point, then relative to it.
    ahead = SampledProfile([5.0, 6.0], [[0.4, -0.3], [0.5, -0.3]])
    np.testing.assert_allclose(ahead.profile(np.array([0.0, 4.9, 5.0, 5.5, 7.0])),
                               [[0, 0], [0, 0], [0, 0], [0.05, 0], [0.1, 0]], atol=1e-15)
    one_track = SampledProfile([0.0, 2.0], [0.0, 0.2])
    np.testing.assert_allclose(one_track.profile(1.0), [0.1, 0.1])
    with pytest.raises(ValueError, match="strictly increasing"):
        SampledProfile([0.0, 1.0, 1.0], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        SampledProfile([0.0, 1.0], np.zeros((2, 3)))


def test_csv_round_trip(tmp_path):
    x = np.linspace(0.0, 10.0, 11)
    z = np.stack([0.01 * np.sin(x + 1.0), -0.02 * np.cos(x)], axis=-1)  # nonzero at both ends
    path = tmp_path / "profile.csv"
    with open(path, "w") as f:
        f.write("x,z_left,z_right\n")
        for xi, (zl, zr) in zip(x, z):
            f.write(f"{float(xi)!r},{float(zl)!r},{float(zr)!r}\n")
    road = load_profile_csv(path)
    np.testing.assert_array_equal(np.asarray(road.x), x)
    np.testing.assert_array_equal(np.asarray(road.z), z)
    # Ridden relative to its first point: flat behind it, the last value held after the end.
    np.testing.assert_allclose(road.profile(0.5), 0.5 * (z[1] - z[0]), atol=1e-15)
    np.testing.assert_allclose(road.profile(-1.0), [0.0, 0.0])
    np.testing.assert_allclose(road.profile(99.0), z[-1] - z[0], atol=1e-15)
    two = tmp_path / "two.csv"
    two.write_text("# measured\n x , z \n0,0\n1,0.02\n\n2,0.01\n")
    road2 = load_profile_csv(str(two))
    np.testing.assert_allclose(road2.z, [[0, 0], [0.02, 0.02], [0.01, 0.01]])
    assert isinstance(parse_road(str(two)), SampledProfile)


BAD_FILES = [
    (
        "x,z_left\n0,0\n1,0\n",
        r"line 1: header 'x,z_left' is not recognised \(missing column\(s\) 'z_right'\)",
    ),
    (
        "x,z_left,z_right,foo\n0,0,0,0\n1,0,0,0\n",
        r"line 1: header .*unexpected extra column\(s\) 'foo'",
    ),
    ("x,z_right,z_left\n0,0,0\n1,0,0\n", r"in the order x,z_left,z_right"),
    ("0,0,0\n1,0,0\n", r"line 1: .*looks like data, not a header"),
    (
        "x,z_left,z_right\n0,0,0\n1,0\n",
        r"line 3: expected 3 comma-separated values \(x,z_left,z_right\) but found 2",
    ),
    ("x,z_left,z_right\n0,0,0\n1,0,0,5\n", r"line 3: expected 3 comma-separated values .* found 4"),
    ("x,z_left,z_right\n0,0,0\n1,abc,0\n", r"line 3, column 2 \('z_left'\): 'abc' is not a number"),
    ("x,z\n0,0\n1,\n", r"line 3, column 2 \('z'\): '' is not a number"),
    ("x,z_left,z_right\n0,0,0\n1,0,nan\n", r"line 3, column 3 \('z_right'\): value 'nan' is not"),
    ("x,z_left,z_right\ninf,0,0\n1,0,0\n", r"line 2, column 1 \('x'\): value 'inf' is not finite"),
    (
        "x,z_left,z_right\n0,0,0\n1,0,0\n1,0,0\n",
        r"line 4, column 1 \('x'\): x = 1\.0 is not greater than x = 1\.0 on line 3",
    ),
    (
        "x,z_left,z_right\n2,0,0\n1,0,0\n",
        r"line 3, .*x = 1\.0 is not greater than x = 2\.0 on line 2; x \(m\) must be strictly",
    ),
    (
        "x,z_left,z_right\n0,0,0\n",
        r"found 1 data row\(s\) after the header; a profile needs at least 2 rows",
    ),
    ("", r"no header and no data"),
]


@pytest.mark.parametrize("content,message", BAD_FILES)
def test_csv_errors(tmp_path, content, message):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(ValueError, match=message) as info:
        load_profile_csv(path)
    assert str(path) in str(info.value)


# -------------------------------------------------------------------------------------------
# parse_road
# -------------------------------------------------------------------------------------------


def test_parse_road():
    assert isinstance(parse_road("step"), Step)
    hump = parse_road("Watt", height=0.08)
    assert isinstance(hump, WattHump) and float(hump.height) == 0.08
    c = parse_road("iso8608:C")
    assert isinstance(c, ISO8608) and float(c.g_d_n0) == pytest.approx(256e-6) and int(c.seed) == 0
    h3 = parse_road("iso8608:h:3", coherence="identical")
    assert float(h3.g_d_n0) == pytest.approx(262144e-6) and int(h3.seed) == 3
    assert h3.coherence == "identical"
    accepted = r"unknown road 'bump'; accepted forms are 'step', 'watt', 'iso8608:<class>'.*\.csv"
    with pytest.raises(ValueError, match=accepted):
        parse_road("bump")
    with pytest.raises(ValueError, match=r"valid classes are A, B, C"):
        parse_road("iso8608:Q")
    with pytest.raises(ValueError, match=r"seed 'x' is not an integer"):
        parse_road("iso8608:C:x")
    with pytest.raises(ValueError, match=r"unknown option\(s\) width for WattHump"):
        parse_road("watt", width=3.0)
    with pytest.raises(ValueError, match=r"option 'seed' conflicts"):
        parse_road("iso8608:C:1", seed=2)
    with pytest.raises(ValueError, match=r"CSV profile takes no options"):
        parse_road("road.csv", height=1.0)


# -------------------------------------------------------------------------------------------
# Validation
# -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make,message",
    [
        (lambda: WattHump(height=-0.1),
         r"WattHump\.height = -0\.1 is out of range; it must be >= 0 m"),
        (lambda: WattHump(length=0.0),
         r"WattHump\.length = 0\.0 is out of range; it must be > 0 m"),
        (lambda: WattHump(length=1.0, height=0.6), r"WattHump\.height must be <= length/2 = 0\.5"),
        (lambda: WattHump(start=float("inf")), r"WattHump\.start = inf is not finite"),
        (lambda: WattHump(start=-2.0),
         r"WattHump\.start = -2\.0 is out of range; it must be >= 0 m\. \(The vehicle starts "
         r"at rest on flat ground"),
        (lambda: Step(start=-0.5), r"Step\.start = -0\.5 is out of range; it must be >= 0 m"),
        (lambda: Step(start=0.0), r"Step\.start = 0 m with ramp = 0 m would put the front "
                                  r"wheels on top of an ideal step.*give start > 0 m or a ramp"),
        (lambda: ISO8608(track=0.0), r"ISO8608\.track = 0\.0 is out of range; it must be > 0 m"),
        (lambda: ISO8608(run_in=-1.0),
         r"ISO8608\.run_in = -1\.0 is out of range; it must be > 0 m\. \(the distance over "
         r"which the road fades in"),
        (lambda: Step(ramp=-0.1),
         r"Step\.ramp = -0\.1 is out of range; it must be >= 0 m\. \(0 gives an ideal step\.\)"),
        (lambda: Step(height=float("nan")), r"Step\.height = nan is not finite"),
        (lambda: ISO8608(g_d_n0=-1e-6),
         r"ISO8608\.g_d_n0 = -1e-06 is out of range; it must be >= 0 m³"),
        (lambda: ISO8608(length=-5.0),
         r"ISO8608\.length = -5\.0 is out of range; it must be > 0 m"),
        (lambda: ISO8608(n_min=2.0, n_max=1.0), r"ISO8608\.n_max must be > n_min = 2\.0"),
        (
            lambda: ISO8608(length=8192.0, n_max=10.0),
            r"ISO8608\.n_max = 10\.0 cycles/m must be below the .*Nyquist .* n_points >= 262144",
        ),
        (lambda: ISO8608(waviness=0.0),
         r"ISO8608\.waviness = 0\.0 is out of range; it must be > 0\. \(ISO 8608: 2\.\)"),
        (
            lambda: ISO8608(coherence="partial"),
            r"ISO8608\.coherence must be 'isotropic', 'independent', 'identical' or a number",
        ),
        (lambda: ISO8608(coherence=-1.0),
         r"ISO8608\.coherence = -1\.0 is out of range; it must be >= 0 m"),
        (lambda: ISO8608(seed=1.5), r"ISO8608\.seed must be an integer"),
        (lambda: ISO8608(n_points=1001), r"ISO8608\.n_points must be an even integer"),
        (lambda: ISO8608(road_class="X"), r"valid classes are A, B, C, D, E, F, G, H"),
    ],
)
def test_validation_errors(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_validation_is_skipped_for_tracers():
    # Under jit the fields are tracers; construction must not raise (nor branch on them).
    value = jax.jit(lambda h: WattHump(height=h).profile(2.85)[0])(0.05)
    assert float(value) == pytest.approx(0.05)
    jax.jit(lambda v: wheel_inputs(Step(), v, 4.0, jnp.linspace(0, 1, 3)))(-1.0)
    assert issubclass(ISO8608, Road) and issubclass(SampledProfile, Road)


# -------------------------------------------------------------------------------------------
# jit / vmap / grad
# -------------------------------------------------------------------------------------------

T = jnp.linspace(0.0, 2.0, 401)
WEIGHTS = jnp.linspace(1.0, 2.0, 4)


def _objective(road, speed, wheelbase=4.36375):
    w = wheel_inputs(road, speed, wheelbase, T)
    return jnp.sum(w**2 * WEIGHTS[None, :]) + jnp.sum(jnp.sin(20 * w))


@pytest.mark.parametrize(
    "name,fun,x0",
    [
        ("hump height", lambda h: _objective(WattHump(height=h), 5.5556), 0.1),
        ("hump length", lambda L: _objective(WattHump(length=L), 5.5556), 3.7),
        ("hump start", lambda x: _objective(WattHump(start=x), 5.5556), 1.0),
        ("speed on hump", lambda v: _objective(WattHump(), v), 5.5556),
        ("wheelbase on hump", lambda b: _objective(WattHump(), 5.5556, b), 4.36375),
        ("ramp", lambda r: _objective(Step(ramp=r), 5.5556), 0.1),
        ("ISO level", lambda g: _objective(ISO8608(g_d_n0=g, seed=7), 16.6789), 256e-6),
        ("speed on ISO", lambda v: _objective(ISO8608("C", seed=7), v), 16.6789),
        ("ISO kappa", lambda k: _objective(ISO8608("C", seed=7, coherence=k), 16.6789), 1.3),
    ],
)
def test_grad_matches_central_differences(name, fun, x0):
    value_and_grad = jax.jit(jax.value_and_grad(fun))  # one compilation for both
    grad = float(value_and_grad(x0)[1])
    # Small step: the objectives are piecewise smooth (hump ends, interpolation nodes) and the
    # step must not straddle a kink; float64 keeps the rounding error far below 1e-6.
    # kappa moves no kink (only the right track's phases), so its objective is smooth and a
    # larger step keeps the difference's rounding error (~1e-16 * 300 / h) small.
    rel = 1e-5 if name == "ISO kappa" else 1e-8
    fd = central_difference(lambda x: float(value_and_grad(x)[0]), x0, rel=rel)
    assert np.isfinite(grad) and grad != 0.0, name
    assert grad == pytest.approx(fd, rel=1e-6), name


def test_no_nan_gradients_outside_the_hump_or_at_zero_height():
    # Includes points more than R = 17.16 m from the crest, where 1 - (x - L/2)^2 / R^2 < 0.
    s = jnp.array([-30.0, -3.0, 1.0, 2.0, 4.7, 9.0, 40.0])

    @jax.jit
    @jax.grad
    def grad_hump(params):
        length, height, start = params
        return jnp.sum(WattHump(length=length, height=height, start=start).profile(s))

    for params in (jnp.array([3.7, 0.1, 1.0]), jnp.array([3.7, 0.0, 1.0])):
        assert np.all(np.isfinite(np.asarray(grad_hump(params))))
    g_step = jax.jit(jax.grad(lambda r: jnp.sum(Step(ramp=r).profile(s))))(0.0)
    assert np.isfinite(float(g_step))


def test_filter_grad_through_road_object():
    road = ISO8608("C", seed=2, coherence=0.5)
    grads = eqx.filter_jit(eqx.filter_grad(lambda r: _objective(r, 16.6789)))(road)
    with_level = jax.jit(
        lambda g: _objective(eqx.tree_at(lambda r: r.g_d_n0, road, g), 16.6789)
    )
    fd = central_difference(lambda g: float(with_level(jnp.asarray(g))), 256e-6, rel=1e-8)
    assert float(grads.g_d_n0) == pytest.approx(fd, rel=1e-6)
    assert np.isfinite(float(grads.kappa))
    assert grads.seed is None  # integer leaf: not differentiated


@pytest.mark.parametrize("road", [WattHump(), ISO8608("C", seed=1)], ids=["watt", "iso"])
def test_vmap_over_speeds_equals_loop(road):
    speeds = jnp.array([3.0, 5.5556, 16.6667, 25.0])
    t = jnp.linspace(0.0, 1.5, 151)
    single = jax.jit(lambda v: wheel_inputs(road, v, 4.36375, t))
    batched = jax.jit(jax.vmap(single))(speeds)
    looped = np.stack([np.asarray(single(v)) for v in speeds])
    np.testing.assert_allclose(batched, looped, rtol=0, atol=1e-14)
    eager = wheel_inputs(road, float(speeds[1]), 4.36375, t)
    np.testing.assert_allclose(eager, looped[1], rtol=0, atol=1e-14)
    road_as_argument = jax.jit(lambda r, v: wheel_inputs(r, v, 4.36375, t))(road, speeds[1])
    np.testing.assert_allclose(road_as_argument, looped[1], rtol=0, atol=1e-14)


def test_vmap_over_seeds_and_levels_equals_loop():
    s = jnp.linspace(-50.0, 50.0, 201)

    def make(seed=0, g_d_n0=None):
        return ISO8608("C", g_d_n0=g_d_n0, seed=seed, length=256.0, n_points=2**14).profile(s)

    batched = jax.jit(jax.vmap(make))(jnp.arange(3))
    single = jax.jit(make)
    for seed in range(3):
        np.testing.assert_allclose(batched[seed], single(seed), rtol=0, atol=1e-14)
    np.testing.assert_allclose(batched[2], make(2), rtol=0, atol=1e-14)  # eager, Python int seed
    levels = jnp.array([16e-6, 256e-6])
    by_level = jax.jit(jax.vmap(lambda g: make(0, g)))(levels)
    # Amplitudes scale with sqrt(G_d(n0)): class C is 4x class A.
    np.testing.assert_allclose(by_level[1], 4.0 * by_level[0], rtol=1e-12, atol=1e-15)


def test_iso8608_realization_does_not_depend_on_field_dtype():
    road = ISO8608("C", seed=2, coherence=1.0, length=256.0, n_points=2**14)
    single = jax.tree_util.tree_map(
        lambda x: x.astype(jnp.float32) if eqx.is_inexact_array(x) else x, road
    )
    s = np.linspace(0.0, 100.0, 501)
    z64 = np.asarray(road.profile(s))
    z32 = np.asarray(single.profile(s.astype(np.float32)))
    assert z32.dtype == np.float32
    np.testing.assert_allclose(z32, z64, atol=1e-4 * np.std(z64))


# -------------------------------------------------------------------------------------------
# Entering the road from flat ground (every road family)
# -------------------------------------------------------------------------------------------


def _road_subclasses(cls=Road):
    for sub in cls.__subclasses__():
        yield sub
        yield from _road_subclasses(sub)


def _entry_roads(tmp_path):
    """At least one instance of every road family, with the settings most likely to start a
    ride with a jump: features at s = 0, profiles that do not start at height 0."""
    csv = tmp_path / "offset.csv"
    csv.write_text("x,z_left,z_right\n-3,0.30,-0.20\n0,0.25,-0.10\n4,0.27,-0.12\n")
    roads = [Step(start=1e-3), Step(start=0.0, ramp=0.5), Step(height=-0.08, start=0.3),
             WattHump(start=0.0), WattHump(),
             SampledProfile([-3.0, 2.0, 9.0], [[0.3, -0.2], [0.1, 0.0], [0.2, 0.1]]),
             SampledProfile([2.0, 9.0], [[0.3, -0.2], [0.2, 0.1]]),
             load_profile_csv(csv)]
    roads += [ISO8608(c, seed=seed, coherence=coh)
              for c, seed in (("A", 0), ("H", 14))
              for coh in ("isotropic", "independent", "identical", 3.0)]
    roads += [ISO8608("C", seed=16).realize(), ISO8608("D", seed=3, run_in=5.0),
              ISO8608("D", seed=3, n_min=None, n_max=10.0)]
    roads.append(Composite(tuple(roads[:3]) + (ISO8608("D", seed=16),)))
    return roads


def test_every_road_family_enters_from_flat_ground(tmp_path):
    roads = _entry_roads(tmp_path)
    families = {type(r) for r in roads}
    missing = set(_road_subclasses()) - families
    assert not missing, f"add an instance of {missing} to _entry_roads"
    behind = np.linspace(-8.0, 0.0, 161)  # where the vehicle stands at t = 0, axles included
    eps = np.array([1e-6, 1e-5, 1e-4])  # the first millimetres of the ride
    for road in roads:
        np.testing.assert_array_equal(np.asarray(road.profile(behind)), 0.0, err_msg=repr(road))
        start = np.asarray(wheel_inputs(road, 22.2, 4.36, jnp.zeros(1)))
        np.testing.assert_array_equal(start, 0.0, err_msg=repr(road))
        # Continuous at s = 0: within a slope of 1 (a 45° ramp) of flat over the first mm.
        z = np.abs(np.asarray(road.profile(eps)))
        assert np.all(z <= eps[:, None]), (road, z)


def test_run_in_window_is_a_smooth_half_cosine():
    run_in = 20.0
    u = np.array([-5.0, 0.0, 5.0, 10.0, 15.0, 20.0, 40.0])
    expected = [0.0, 0.0, (1 - np.cos(np.pi / 4)) / 2, 0.5, (1 - np.cos(3 * np.pi / 4)) / 2, 1.0,
                1.0]
    np.testing.assert_allclose(np.asarray(run_in_window(u, run_in)), expected, atol=1e-15)
    # Zero slope at both ends (derivative pi/(2 L) sin(pi u / L)).
    slope = jax.vmap(jax.grad(lambda x: run_in_window(x, run_in)))(jnp.array([1e-9, 10.0,
                                                                                20.0 - 1e-9]))
    np.testing.assert_allclose(slope, [0.0, np.pi / (2 * run_in), 0.0], atol=1e-9)


def test_iso8608_stationary_after_the_run_in():
    road = ISO8608("C", seed=5)
    x, z = (np.asarray(a) for a in road.grid())
    s = np.linspace(0.0, 300.0, 6001)
    ridden = np.asarray(road.profile(s))
    stationary = np.stack([np.interp(s, x, z[:, i]) for i in range(2)], axis=-1)
    after = s >= RUN_IN
    np.testing.assert_allclose(ridden[after], stationary[after], atol=1e-15)
    assert np.all(np.abs(ridden[~after]) <= np.abs(stationary[~after]) + 1e-15)


def test_iso8608_default_band_is_the_standards():
    road = ISO8608("C", seed=2)
    assert (float(road.n_min), float(road.n_max)) == (0.011, 2.83)  # ISO 8608, cycles/m
    _, z = _grid_samples(road)
    spec = np.abs(np.fft.rfft(z, axis=0))
    n = np.arange(spec.shape[0]) / float(road.length)
    inband = (n >= 0.011) & (n <= 2.83)
    assert spec[~inband].max() < 1e-10 * spec[inband].min()
    # The variance is the PSD's integral over the band (class C: G0 n0^2 (1/0.011 - 1/2.83)).
    expected = CLASS_C * N0**2 * (1 / 0.011 - 1 / 2.83)
    np.testing.assert_allclose(np.var(z, axis=0), expected, rtol=2e-3)


def test_isotropic_coherence_against_the_bessel_function():
    import scipy.special

    n = np.geomspace(1e-3, 3.0, 200)
    gamma = jax.jit(isotropic_coherence)
    for track, w in ((1.426, 2.0), (1.8, 2.0), (1.426, 1.5), (1.426, 3.0)):
        nu, x = w / 2, 2 * np.pi * n * track
        expected = 2 ** (1 - nu) / scipy.special.gamma(nu) * x**nu * scipy.special.kv(nu, x)
        np.testing.assert_allclose(np.asarray(gamma(n, track, w)), expected,
                                   rtol=1e-8, atol=1e-14)
    assert float(isotropic_coherence(0.0, 1.426)) == 1.0
    # Differentiable in the track and the waviness (central differences, float64).
    for fun, x0 in ((lambda b: isotropic_coherence(0.1, b), 1.426),
                    (lambda w: isotropic_coherence(0.3, 1.426, w), 2.0)):
        assert float(jax.grad(fun)(x0)) == pytest.approx(
            central_difference(lambda v: float(fun(v)), x0), rel=1e-6)


def test_iso8608_realized_coherence_is_isotropic():
    # Long realizations (16 km each), as in test_iso8608_coherence_model, averaged over four
    # seeds: one realization's per-harmonic phase perturbations are a finite random sample, and
    # its band means scatter by ~0.03 about the model (observed errors of the mean of four
    # <= 0.022). Reading gamma as the magnitude-squared coherence would miss by up to 0.16.
    length, n_points, track = 16384.0, 2**19, 1.426
    estimates = []
    for seed in range(4):
        road = ISO8608("C", seed=seed, length=length, n_points=n_points, track=track)
        _, z = _grid_samples(road)
        f, msc = scipy.signal.coherence(z[:, 0], z[:, 1], fs=n_points / length, nperseg=4096)
        estimates.append(msc)
    msc = np.mean(estimates, axis=0)
    expected = np.asarray(road.track_coherence(f)) ** 2  # the model's magnitude-squared coherence
    edges = np.array([0.02, 0.04, 0.08, 0.12, 0.18, 0.3, 0.5, 2.0])
    for lo, hi in zip(edges[:-1], edges[1:]):
        band = (f >= lo) & (f < hi)
        assert abs(msc[band].mean() - expected[band].mean()) < 0.04, (lo, hi)
    # Long waves common to both tracks, short ones nearly independent.
    assert expected[(f > 0.015) & (f < 0.03)].min() > 0.9
    assert msc[(f > 0.6) & (f < 2.0)].mean() < 0.05
    # A wider track is less coherent.
    wide = ISO8608("C", seed=1, track=3.0)
    assert np.all(np.asarray(wide.track_coherence(f[1:])) < expected[1:] ** 0.5 + 1e-12)


def test_iso8608_tracks_left_right_within_a_vehicles_tilt():
    # Class D at 50 km/h over an 8 s ride, 20 seeds: the isotropic tracks differ by at most
    # 8 cm (3.2° across the 1.43 m track); independent tracks by up to tens of cm.
    t = np.arange(0.0, 8.0, 1e-3)
    worst = {}
    for coherence in ("isotropic", "independent"):
        diffs = []
        for seed in range(20):
            w = np.asarray(wheel_inputs(ISO8608("D", seed=seed, coherence=coherence), 50 / 3.6,
                                        4.36375, t))
            diffs.append(max(np.abs(w[:, 0] - w[:, 1]).max(), np.abs(w[:, 2] - w[:, 3]).max()))
        worst[coherence] = max(diffs)
    assert worst["isotropic"] <= 0.08, worst
    assert worst["independent"] > 1.5 * worst["isotropic"], worst


def test_with_track_sets_every_random_road():
    road = Composite((WattHump(), ISO8608("C", seed=1)))
    moved = with_track(road, 1.9)
    assert float(moved.roads[1].track) == 1.9 and moved.roads[0] is road.roads[0]
    assert with_track(WattHump(), 1.9) == WattHump()
    with pytest.raises(ValueError, match=r"with_track\.track = -1\.0 is out of range"):
        with_track(ISO8608("C"), -1.0)


def test_grad_through_track_and_run_in():
    for field, x0 in (("track", 1.426), ("run_in", 20.0)):
        def fun(v, field=field):
            return _objective(ISO8608("C", seed=7, **{field: v}), 16.6789)

        value_and_grad = jax.jit(jax.value_and_grad(fun))
        grad = float(value_and_grad(x0)[1])
        fd = central_difference(lambda x: float(value_and_grad(x)[0]), x0, rel=1e-5)
        assert np.isfinite(grad) and grad != 0.0, field
        assert grad == pytest.approx(fd, rel=1e-5), field
