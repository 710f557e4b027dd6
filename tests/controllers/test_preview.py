"""The wheelbase preview: road estimate under the front wheels, the delay line, the registered
preview controllers, their gradients and their input checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ambujax
import ambujax.simulation as S
from ambujax import sensors
from ambujax.controllers import OutputFeedback, Preview, WithPreview
from ambujax.controllers import output_feedback as OF
from ambujax.controllers import preview as PV

DT = 1e-3  # s
WHEELBASE = float(ambujax.Params().geometry.wheelbase)
WHOLE = WHEELBASE / (800 * DT)  # m/s: the wheelbase takes exactly 800 samples (19.6 km/h)
REAR0 = PV.REAR_LEADS.index(0.0)  # the tap that reads the road the rear wheels meet now


def _sof():
    return OutputFeedback(OF.default_gain())


def _ride(controller, speed=WHOLE, duration=2.5, road=None, **kw):
    return ambujax.simulate(ambujax.Params(), road or ambujax.road.WattHump(), controller,
                            speed=speed, duration=duration, dt=DT, **kw)


def test_road_estimate_is_the_road_and_the_delay_is_exact_at_the_sample_level():
    """With ideal sensors and a long leak the estimate from the front axle's chassis sensors is
    the road the simulator drives under the front wheels (the wheel's equation of motion and the
    integral of its velocity, no road knowledge); the lead-0 tap, at a speed where the wheelbase
    is 800 whole samples, is that estimate 800 samples earlier (to rounding: the buffered and
    the recorded estimate are computed in different kernels; a delay one sample off differs by
    ten orders of magnitude more), and so the rear wheels' road (so is the lead-0 tap: the
    gradient test feeds it). With its zero gain the ride is the base controller's, to rounding
    (the two programs are fused apart)."""
    p = ambujax.Params()
    base = _sof()
    ctrl = WithPreview(base, Preview.from_params(p, leak=1e4))
    traj = _ride(ctrl)
    road_hat = np.asarray(traj.controller_state[1]["road"])
    rear = np.asarray(traj.controller_state[1]["rear"])
    road = np.asarray(traj.road)
    assert road[:, :2].max() > 0.09  # the hump (0.1 m) is under the front wheels in the ride
    # The estimate at sample k is read with the sensors at k (the road at k).
    np.testing.assert_allclose(road_hat, road[:, :2], atol=2e-5)
    tol = 1e-13 * float(np.max(np.abs(road_hat)))
    np.testing.assert_allclose(rear[800:], road_hat[:-800], rtol=0, atol=tol)
    for off in (799, 801):
        assert np.max(np.abs(rear[off:] - road_hat[:-off])) > 1e6 * tol
    np.testing.assert_allclose(rear, road[:, 2:], atol=2e-5)
    assert road[:, 2:].max() > 0.09  # and the rear wheels' too
    # The base controller's step on its own, not folded into the plant's step (folding regroups
    # the arithmetic: `tests/test_front_end.py` compares the two to rounding).
    old, S._FOLD_FRONT_END = S._FOLD_FRONT_END, False
    try:
        alone = _ride(base)
    finally:
        S._FOLD_FRONT_END = old
    for name in ("x", "force"):  # each signal to 1e-12 of its own peak
        a, b = np.asarray(getattr(alone, name)), np.asarray(getattr(traj, name))
        assert np.all(np.abs(b - a) <= 1e-12 * np.max(np.abs(a), axis=0)), name


def test_leak_high_passes_the_estimate():
    """With a 1 s leak a constant road under the front wheels (after a step) is forgotten with
    that time constant: the estimate decays as the high-passed step."""
    p = ambujax.Params()
    ctrl = WithPreview(_sof(), Preview.from_params(p, leak=1.0))
    traj = _ride(ctrl, road=ambujax.road.Step(), duration=3.5)
    road = np.asarray(traj.road[:, 0])
    est = np.asarray(traj.controller_state[1]["road"][:, 0])
    k0 = int(np.argmax(road > 0.5 * road.max()))  # the step under the front wheel
    h = road.max()
    for secs in (1.0, 2.0):
        k = k0 + int(secs / DT)
        assert est[k] == pytest.approx(h * np.exp(-secs), rel=0.05)


@pytest.mark.slow  # one of the suite's heaviest (pytest -m slow runs it)
def test_preview_gain_and_speed_gradients_match_central_differences():
    """Reverse mode through the delay line (buffer writes and interpolated reads) against
    central differences, in float64: d a_w / d preview gain, and d a_w / d speed (the speed
    enters the taps' delays through the CAN reading)."""
    p = ambujax.Params()
    gain0 = np.zeros((4, 2 * (len(PV.REAR_LEADS) + len(PV.FRONT_DELAYS))))
    gain0[2:, 2 * REAR0:2 * REAR0 + 2] = -3000.0 * np.eye(2)  # rear motors from the rear road

    def a_w(g, speed):
        ctrl = WithPreview(_sof(), Preview.from_params(p, gain=g))
        traj = ambujax.simulate(p, ambujax.road.WattHump(), ctrl, speed=speed,
                                duration=2.0, dt=DT)
        return ambujax.simulation.ride_metrics(traj)["a_w"]

    speed = 5.3  # m/s: a wheelbase of 823.3 samples (interpolated)
    g, s = jax.jit(jax.grad(a_w, argnums=(0, 1)))(jnp.asarray(gain0), speed)
    f = jax.jit(a_w)
    e = jnp.zeros_like(gain0)
    for i, j in ((2, 2 * REAR0), (3, 2 * REAR0 + 1), (0, 0)):
        h = 50.0
        fd = (f(gain0 + e.at[i, j].set(h), speed) - f(gain0 - e.at[i, j].set(h), speed)) / (2 * h)
        assert float(g[i, j]) == pytest.approx(float(fd), rel=1e-5, abs=1e-12)
    h = 1e-4
    fd = (f(gain0, speed + h) - f(gain0, speed - h)) / (2 * h)
    assert float(s) == pytest.approx(float(fd), rel=1e-4)


def test_registered_preview_controllers_build_vmap_and_start_as_their_base():
    for name, base in (("sof_preview", "sof"), ("sof_mrac_preview", "sof_mrac")):
        spec = ambujax.controllers.get(name)
        have = [t.name for t in spec.tunables]
        assert have == [t.name for t in ambujax.controllers.get(base).tunables] + [
            "preview_gain", "preview_leak"]
        ctrl = spec.make(ambujax.Params())
        assert isinstance(ctrl, WithPreview) and type(ctrl).chassis_sensors
        assert np.all(np.asarray(ctrl.preview.gain) == 0.0)
    spec = ambujax.controllers.get("sof_preview")
    p = ambujax.Params()
    shape = spec.tunable("preview_gain").shape

    def a_w(scale):
        ctrl = spec.make(p, {"preview_gain": scale * jnp.ones(shape)})
        traj = ambujax.simulate(p, ambujax.road.WattHump(), ctrl, duration=1.0, dt=DT)
        return ambujax.simulation.ride_metrics(traj)["a_w"]

    batch = jax.jit(jax.vmap(a_w))(jnp.array([0.0, 100.0]))
    assert np.all(np.isfinite(np.asarray(batch))) and batch[0] != batch[1]


def test_chassis_sensors_read_the_plant_and_the_speed():
    """The chassis readings are the plant's suspension deflections and the CAN speed; a
    controller without chassis_sensors gets None there."""
    model = ambujax.model.build_model(ambujax.Params())
    out = sensors.sensor_output(model, chassis=True)
    assert out.c.shape == (sensors.N_MOUNT + sensors.N_CHASSIS, model.n_states)
    np.testing.assert_array_equal(np.asarray(out.c[24:28, :model.n_dof]),
                                  np.asarray(model.suspension_rows))
    y = jnp.arange(37.0)
    m = sensors.from_readings(y)
    assert float(m.speed) == 36.0 and m.hub_acceleration.shape == (4,)
    assert sensors.from_readings(y[:24]).speed is None
    with pytest.raises(ValueError, match="length 30"):
        sensors.from_readings(y[:30])


class _Reads(ambujax.Controller):
    chassis_sensors = True

    def init(self, dt):
        return jnp.zeros(2)

    def step(self, state, meas, dt):
        return jnp.zeros(4), jnp.stack([meas.speed, meas.suspension[0]])


@pytest.mark.slow  # one of the suite's heaviest (pytest -m slow runs it)
def test_a_chassis_controller_reads_the_speed_and_the_deflection_with_their_noise():
    traj = _ride(_Reads(), speed=7.0, duration=0.5)
    rec = np.asarray(traj.controller_state)
    np.testing.assert_array_equal(rec[:, 0], 7.0)
    np.testing.assert_allclose(rec[:, 1], np.asarray(traj.suspension[:, 0]), atol=1e-12)
    noisy = _ride(_Reads(), speed=7.0, duration=0.5,
                  noise=ambujax.SensorNoise(chassis_bias=(0.0, 0.0, 0.0, 0.1)))
    np.testing.assert_allclose(np.asarray(noisy.controller_state)[:, 0], 7.1)


def test_bad_preview_settings_and_speeds_are_named():
    p = ambujax.Params()
    with pytest.raises(ValueError, match="front_delays"):
        Preview.from_params(p, front_delays=(-0.1,))
    with pytest.raises(ValueError, match=r"gain has shape \(4, 3\)"):
        Preview.from_params(p, gain=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="min_speed"):
        Preview.from_params(p, min_speed=0.0)
    ctrl = WithPreview(_sof(), Preview.from_params(p, min_speed=5.0))
    with pytest.raises(ValueError, match=r"speed = 4 m/s is below the lowest speed .*min_speed"):
        _ride(ctrl, speed=4.0, duration=0.5)
    with pytest.raises(ValueError, match="chassis_bias"):
        ambujax.SensorNoise(chassis_bias=(0.0,) * 3)


def test_the_study_file_is_the_default_problem_with_preview():
    """studies/preview.toml is studies/design.toml with the preview controller (same
    scenarios, objective and margin; the same start, and beside it the preview design of its
    earlier runs) and the preview gain's larger Adam steps."""
    from pathlib import Path

    from ambujax.analysis import optimize as O

    studies = Path(__file__).resolve().parents[2] / "studies"
    cfg, base = (O.load_config(studies / f) for f in ("preview.toml", "design.toml"))
    assert cfg["optimize"]["controller"] == "sof_mrac_preview"
    assert base["optimize"]["controller"] == "sof_mrac"
    for key in ("objective", "margin", "duration", "dt"):
        assert cfg["optimize"][key] == base["optimize"][key], key
    assert cfg["optimize"]["start"] == [*base["optimize"]["start"],
                                        str(studies / "designs" / "sof_mrac_preview.toml")]
    assert cfg["scenario"] == base["scenario"]
    s = O.settings_from_config(cfg)
    assert s.step_scale == (("sof_mrac_preview.preview_gain", 8.0),)
