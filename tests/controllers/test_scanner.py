"""The look-ahead road scanner (`ambujax.sensors.RoadScanner`) and the preview part that reads
it: the readings are the road ahead of the front axle, the delay line reads the same places as
the wheelbase preview, noise and dropouts have the statistics asked for, the held reading is the
last valid one, gradients flow, bad settings are named."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ambujax
from ambujax import sensors
from ambujax.controllers import OutputFeedback, Preview, WithPreview
from ambujax.controllers import output_feedback as OF
from ambujax.controllers import preview as PV
from ambujax.sensors import RoadScanner

DT = 1e-3  # s
WHEELBASE = float(ambujax.Params().geometry.wheelbase)
WHOLE = WHEELBASE / (800 * DT)  # m/s: the wheelbase takes exactly 800 samples
AHEAD = 200  # samples: a scanner a quarter wheelbase ahead reads the road 200 samples early
DISTANCE = WHEELBASE / 4


def _sof():
    return OutputFeedback(OF.default_gain())


def _ride(controller, speed=WHOLE, duration=2.5, road=None, **kw):
    road = road or ambujax.road.WattHump(start=2.0)
    return ambujax.simulate(ambujax.Params(), road, controller, speed=speed,
                            duration=duration, dt=DT, **kw)


LONG = 1e4  # s: a high-pass this slow passes a 2.5 s ride to 3e-5 m


def _scan_preview(scanner, leak=LONG, **kw):
    return WithPreview(_sof(), Preview.from_params(ambujax.Params(), scanner=scanner,
                                                   leak=leak, **kw))


def test_an_ideal_scanner_reads_the_road_ahead_and_the_taps_read_the_same_places():
    """With no noise, no dropout and a long leak the buffer's newest entry at sample k is the
    road the front wheels meet `AHEAD` samples later, and the delay line read one wheelbase
    back (+ the look-ahead) is that entry 1000 samples earlier, bit for bit, and the road under
    the rear wheels now: the taps' delays grow by distance / v, so each tap reads the place on
    the road it read without the scanner. With zero gain the ride is the base controller's, to
    rounding (the two programs are fused apart)."""
    ctrl = _scan_preview(RoadScanner(distance=DISTANCE))
    traj = _ride(ctrl)
    road = np.asarray(traj.road)
    newest = np.asarray(traj.controller_state[1]["road"])
    rear = np.asarray(traj.controller_state[1]["rear"])
    assert road[:, :2].max() > 0.09 and road[:, 2:].max() > 0.09
    np.testing.assert_allclose(newest[:-AHEAD], road[AHEAD:, :2], atol=3e-5)
    np.testing.assert_array_equal(rear[800 + AHEAD:], newest[:-(800 + AHEAD)])
    np.testing.assert_allclose(rear[800 + AHEAD:], road[800 + AHEAD:, 2:], atol=3e-5)
    # The hump reaches the scan before the front wheels: 200 samples earlier.
    k_scan = int(np.argmax(newest[:, 0] > 0.05))
    k_front = int(np.argmax(road[:, 0] > 0.05))
    assert k_front - k_scan == AHEAD
    # The base controller's step on its own, not folded into the plant's step (folding regroups
    # the arithmetic: `tests/test_front_end.py` compares the two to rounding).
    import ambujax.simulation as S
    old, S._FOLD_FRONT_END = S._FOLD_FRONT_END, False
    try:
        alone = _ride(_sof())
    finally:
        S._FOLD_FRONT_END = old
    x_alone, x = np.asarray(alone.x), np.asarray(traj.x)
    # Each state to 1e-12 of its own peak.
    assert np.all(np.abs(x - x_alone) <= 1e-12 * np.max(np.abs(x_alone), axis=0))


def test_a_front_lead_reads_the_road_the_front_wheels_meet_later():
    """A front tap of delay −τ (a lead) drives the force with the road the front wheels meet
    τ later: with a unit gain from it to the FL motor the commanded force (before the base
    controller's, zero here) is that road."""
    lead = 0.1  # s: 100 samples, inside the scanner's 200
    gain = np.zeros((4, 2))
    gain[0, 0] = 1.0

    class Zero(ambujax.Controller):
        def init(self, dt):
            return ()

        def step(self, state, meas, dt):
            return jnp.zeros(4), ()

    ctrl = WithPreview(Zero(), Preview.from_params(
        ambujax.Params(), gain=gain, rear_leads=(), front_delays=(-lead,),
        scanner=RoadScanner(distance=DISTANCE), leak=LONG))
    traj = _ride(ctrl, duration=1.5)
    road = np.asarray(traj.road[:, 0])
    # The command at sample k is computed from the readings at k (the road at k + 100).
    force = np.asarray(traj.force_cmd[:, 0])
    np.testing.assert_allclose(force[:-100], road[100:], atol=3e-5)
    assert road.max() > 0.09
    k_force, k_road = (int(np.argmax(x > 0.05)) for x in (force, road))
    assert k_road - k_force == 100


def test_the_scan_is_high_passed_like_the_estimate():
    """A step ahead: with a 1 s leak the buffer's entry decays as the high-passed step (no
    lasting preview force on a level change), as the front axle's estimate does."""
    traj = _ride(_scan_preview(RoadScanner(distance=DISTANCE), leak=1.0),
                 road=ambujax.road.Step(start=3.0), duration=3.5)
    scan = np.asarray(traj.controller_state[1]["road"][:, 0])
    road = np.asarray(traj.road[:, 0])
    h = road.max()
    k0 = int(np.argmax(scan))  # the (ramped) step has reached the scan
    assert k0 == int(np.argmax(road >= h)) - AHEAD
    assert scan[k0] == pytest.approx(h, rel=0.03)
    for secs in (1.0, 2.0):
        assert scan[k0 + int(secs / DT)] == pytest.approx(scan[k0] * np.exp(-secs), rel=1e-3)


def test_dropouts_have_the_fraction_and_burst_length_asked_for_and_are_seeded():
    s = RoadScanner(distance=2.0, dropout=0.1, burst=0.05, seed=3)
    lost = np.asarray(jax.jit(lambda sc: sc.lost(400_000, DT, jnp.float64))(s))
    assert set(np.unique(lost)) == {0.0, 1.0}
    assert lost.mean() == pytest.approx(0.1, abs=0.01)
    starts = np.flatnonzero(np.diff(lost) == 1.0)
    assert lost.sum() / starts.size * DT == pytest.approx(0.05, rel=0.1)
    again = np.asarray(s.lost(400_000, DT, jnp.float64))
    np.testing.assert_array_equal(lost, again)
    other = np.asarray(RoadScanner(distance=2.0, dropout=0.1, burst=0.05, seed=4).lost(
        400_000, DT, jnp.float64))
    assert np.any(other != lost)
    assert not np.any(np.asarray(RoadScanner(distance=2.0).lost(10_000, DT, jnp.float64)))


def test_noise_has_its_standard_deviation_and_a_lost_reading_is_held():
    """The scanner's readings carry white noise of the asked standard deviation on each track;
    while a reading is lost (flag 0, reading 0) the preview holds the last valid one (seen
    through a long leak)."""
    t = jnp.arange(100_000) * DT
    flat = ambujax.road.Step(height=0.0)
    r = np.asarray(RoadScanner(distance=1.0, noise=0.002).readings(flat, 5.0, t, DT))
    assert r[:, :2].std() == pytest.approx(0.002, rel=0.02)
    assert abs(np.corrcoef(r[:, 0], r[:, 1])[0, 1]) < 0.02
    np.testing.assert_array_equal(r[:, 2], 1.0)

    scanner = RoadScanner(distance=DISTANCE, noise=0.001, dropout=0.3, burst=0.05, seed=1)
    traj = _ride(_scan_preview(scanner))
    t = jnp.asarray(traj.t)
    read = np.asarray(scanner.readings(ambujax.road.WattHump(start=2.0), WHOLE, t, DT))
    held = np.asarray(traj.controller_state[1]["road"])
    valid = read[:, 2] > 0.5
    assert 0.2 < 1 - valid.mean() < 0.4
    np.testing.assert_array_equal(read[~valid, :2], 0.0)
    last = np.zeros(2)
    expect = np.empty_like(held)
    for k in range(len(valid)):
        if valid[k]:
            last = read[k, :2]
        expect[k] = last
    np.testing.assert_allclose(held, expect, atol=3e-5)
    assert np.abs(np.diff(expect[:, 0])).max() > 1e-3  # noise steps of 1 mm are resolved


def test_scan_gradients_match_central_differences():
    """Reverse mode through the scanner's readings and the leads (negative delays), float64:
    d a_w / d the gains on a front lead, and d a_w / d the scanner's distance (it moves where
    the road is read and the taps' delays; the buffer is sized for the built distance, so the
    derivative is taken at it, through a perturbation of the scanner's leaf)."""
    p = ambujax.Params()
    gain0 = np.zeros((4, 4))
    gain0[:, 0] = -2000.0
    base = WithPreview(_sof(), Preview.from_params(
        p, gain=gain0, rear_leads=(), front_delays=(-0.1, -0.2),
        scanner=RoadScanner(distance=1.5, noise=0.001)))

    def a_w(g, dd):
        ctrl = eqx.tree_at(lambda c: (c.preview.gain, c.preview.scanner.distance), base,
                           (g, base.preview.scanner.distance + dd))
        traj = ambujax.simulate(p, ambujax.road.WattHump(start=1.0), ctrl, speed=5.3,
                                duration=1.5, dt=DT)
        return ambujax.simulation.ride_metrics(traj)["a_w"]

    g, d = jax.jit(jax.grad(a_w, argnums=(0, 1)))(jnp.asarray(gain0), 0.0)
    f = jax.jit(a_w)
    e = jnp.zeros_like(gain0)
    for i, j in ((0, 0), (2, 2)):
        h = 50.0
        fd = (f(gain0 + e.at[i, j].set(h), 0.0) - f(gain0 - e.at[i, j].set(h), 0.0)) / (2 * h)
        assert float(g[i, j]) == pytest.approx(float(fd), rel=1e-5, abs=1e-12)
    h = 1e-4
    fd = (f(gain0, h) - f(gain0, -h)) / (2 * h)
    assert abs(float(fd)) > 0
    assert float(d) == pytest.approx(float(fd), rel=1e-4)


@pytest.mark.slow  # one of the suite's heaviest (pytest -m slow runs it)
def test_the_registered_scanner_controller_vmaps_over_noise():
    spec = ambujax.controllers.get("sof_mrac_scan")
    ctrl = spec.make(ambujax.Params())
    assert ctrl.road_scanner is PV.SCANNER
    assert spec.tunable("preview_gain").shape == (4, 94)
    shape = spec.tunable("preview_gain").shape
    gain = jnp.zeros(shape).at[:, -2].set(-3000.0)  # every motor from the longest front lead

    def a_w(noise):
        c = spec.make(ambujax.Params(), {"preview_gain": gain})
        c = eqx.tree_at(lambda c: c.preview.scanner.noise, c, noise)
        traj = ambujax.simulate(ambujax.Params(), ambujax.road.WattHump(), c,
                                duration=1.0, dt=DT)
        return ambujax.simulation.ride_metrics(traj)["a_w"]

    out = np.asarray(jax.jit(jax.vmap(a_w))(jnp.array([0.0, 0.01])))
    assert np.all(np.isfinite(out)) and out[0] != out[1]


def test_scanner_readings_and_bad_settings_are_named():
    model = ambujax.model.build_model(ambujax.Params())
    out = sensors.sensor_output(model, chassis=True, scan=True)
    assert out.c.shape[0] == sensors.N_MOUNT + sensors.N_CHASSIS + sensors.N_SCAN
    np.testing.assert_array_equal(np.asarray(out.c[-3:]), 0.0)
    m = sensors.from_readings(jnp.arange(40.0))
    assert m.scan.tolist() == [37.0, 38.0] and float(m.scan_valid) == 39.0
    assert float(m.speed) == 36.0
    with pytest.raises(ValueError, match="chassis = True"):
        sensors.sensor_output(model, chassis=False, scan=True)
    with pytest.raises(ValueError, match=r"RoadScanner.distance = -1.0 .*>= 0 m"):
        RoadScanner(distance=-1.0)
    with pytest.raises(ValueError, match=r"RoadScanner.dropout = 1.0 .*\[0, 1\)"):
        RoadScanner(distance=1.0, dropout=1.0)
    with pytest.raises(ValueError, match="RoadScanner.burst"):
        RoadScanner(distance=1.0, burst=0.0)
    with pytest.raises(ValueError, match="RoadScanner.noise"):
        RoadScanner(distance=1.0, noise=np.nan)
    with pytest.raises(TypeError, match="RoadScanner or None"):
        Preview.from_params(ambujax.Params(), scanner=2.0)
    with pytest.raises(ValueError, match="give the preview a RoadScanner"):
        Preview.from_params(ambujax.Params(), front_delays=(-0.1,))
    with pytest.raises(ValueError, match="sizes the preview's buffer"):
        jax.jit(lambda d: Preview.from_params(ambujax.Params(),
                                              scanner=RoadScanner(distance=d)).gain)(1.0)


def test_the_scanner_study_file_is_the_preview_problem_with_the_scanner():
    """studies/scanner.toml is studies/preview.toml with the scanner controller (same
    scenarios but for their run-up, objective, margin, ride settings), started from its own
    design."""
    from pathlib import Path

    from ambujax import design as D
    from ambujax.analysis import optimize as O

    studies = Path(__file__).resolve().parents[2] / "studies"
    cfg, base = (O.load_config(studies / f) for f in ("scanner.toml", "preview.toml"))
    assert cfg["optimize"]["controller"] == "sof_mrac_scan"
    for key in ("objective", "margin", "duration", "dt", "learning_rate"):
        assert cfg["optimize"][key] == base["optimize"][key], key
    # The same rides, the step and the hump 3 m into them (the scanner looks 2 m ahead).
    assert [{k: v for k, v in sc.items() if k != "lead_m"} for sc in cfg["scenario"]] == \
        base["scenario"]
    assert [sc.get("lead_m") for sc in cfg["scenario"]] == [3.0] * 4 + [None] * 2
    assert cfg["optimize"]["start"] == [str(studies / "designs" / "sof_mrac_scan.toml")]
    _, scan = D.read_design(studies / "designs" / "sof_mrac_scan.toml")
    assert scan["sof_mrac_scan.preview_gain"].shape == (4, 94)
    assert O.settings_from_config(cfg).step_scale == (("sof_mrac_scan.preview_gain", 8.0),)
