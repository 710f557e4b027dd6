"""Payloads that join, leave and move during a ride (`LoadSchedule`), and the air-spring
stiffness factor, against a static reference that shares no code with the simulator."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ambujax import params as P
from ambujax import road as R
from ambujax import simulation as S
from ambujax.controllers import Passive


def _static_strokes(k, xm, ym, fx, fy, fz):
    """Strokes (m, positive = extension) of a rigid floor on four springs `k` (N/m) at the
    mounts (`xm` forward, `ym` left, m) under extra downward loads `fz` (N) at (`fx`, `fy`):
    the strokes form a plane ``s = a + b x + c y`` (rigid compartment on a rigid body), and the
    spring forces balance the loads' force and both moments."""
    a = np.stack([np.ones(4), xm, ym], axis=1)  # stroke plane coefficients -> strokes
    # Spring forces k s push the compartment up; the loads push it down.
    m = (a * k[:, None]).T @ a
    rhs = -np.array([np.sum(fz), np.sum(fz * fx), np.sum(fz * fy)])
    return a @ np.linalg.solve(m, rhs)


# The rate factor's case is slow-marked (suite time): the nominal case covers the schedule; the
# factor is also exercised by the uncertainty set's by-hand test (tests/design/test_uncertainty.py).
@pytest.mark.parametrize("factor", [1.0, pytest.param(1.3, marks=pytest.mark.slow)])
def test_joining_leaving_and_moving_settle_to_the_static_deflection(factor):
    """100 kg stands at A from the start (levelled); 200 kg joins at B; then the 100 kg leaves
    A for C. At the end of each stretch the strokes equal those of a rigid floor on the
    levelled springs under the changed weights; a stiffer spring (factor 1.3) sags less."""
    params = P.Params()
    params = P.set_path(params, "air_spring.damping", jnp.asarray(4000.0))
    params = P.set_path(params, "air_spring.stiffness_factor", jnp.asarray(factor))
    pts = np.array([[0.9, -0.4], [-1.1, 0.5], [0.3, 0.6]])  # A, B, C: (dx, dy) from the centre
    mass = np.array([[100.0, 0.0, 0.0], [100.0, 200.0, 0.0], [0.0, 200.0, 100.0]])
    sched = S.LoadSchedule(times=(2.0, 5.0), mass=mass, dx=pts[:, 0], dy=pts[:, 1])
    dt = 1e-3
    traj = S.simulate(params, R.Step(height=0.0), Passive(), duration=8.0, dt=dt,
                      load_change=sched, unroll=1)
    assert int(traj.status) == S.STATUS_OK
    levelled = sched.params_at(params, 0)
    k = np.asarray(P.air_spring_stiffness(levelled))
    np.testing.assert_allclose(k, factor * np.asarray(P.air_spring_stiffness(
        P.set_path(levelled, "air_spring.stiffness_factor", jnp.asarray(1.0)))), rtol=1e-12)
    xm, ym = (np.asarray(v) for v in P.avi_mounts(params))
    xc, yc = (float(v) for v in P.avi_centre(params))
    stroke = np.asarray(traj.stroke)
    assert np.max(np.abs(stroke[: int(1.9 / dt)])) < 1e-9  # levelled: no sag before the change
    sags = []
    for j, t_end in ((1, 4.99), (2, 7.99)):
        dm = (mass[j] - mass[0]) * float(params.gravity)
        want = _static_strokes(k, xm - xc, ym - yc, pts[:, 0], pts[:, 1], dm)
        got = stroke[int(round(t_end / dt))]
        # The stretch has settled to within 0.5 % of the sag (damping ratio about 0.9, 3 s).
        np.testing.assert_allclose(got, want, rtol=5e-3, atol=5e-3 * np.max(np.abs(want)))
        sags.append(want)
    assert np.min(sags[0]) < -0.05  # a sag the test can see (200 kg on the soft springs)
    if factor != 1.0:
        np.testing.assert_allclose(sags[0] * factor, _static_strokes(
            k / factor, xm - xc, ym - yc, pts[:, 0], pts[:, 1],
            (mass[1] - mass[0]) * float(params.gravity)), rtol=1e-10)


@pytest.mark.slow  # one of the suite's heaviest (pytest -m slow runs it)
def test_a_load_change_is_the_one_stretch_schedule():
    """`LoadChange` and the equivalent `LoadSchedule` give the same ride bit for bit."""
    change = S.LoadChange(time=0.3, mass=90.0, dx=0.5, dy=-0.2)
    kw = dict(duration=0.6, dt=1e-3, unroll=1)
    a = S.simulate(P.Params(), R.WattHump(start=1.0), Passive(), load_change=change, **kw)
    b = S.simulate(P.Params(), R.WattHump(start=1.0), Passive(),
                   load_change=change.schedule(), **kw)
    np.testing.assert_array_equal(np.asarray(a.pelvis_wk), np.asarray(b.pelvis_wk))
    np.testing.assert_array_equal(np.asarray(a.stroke), np.asarray(b.stroke))


@pytest.mark.parametrize("kw, match", [
    (dict(times=(1.0, 0.5), mass=np.zeros((3, 1)), dx=[0.0], dy=[0.0]), "strictly increasing"),
    (dict(times=(1.0,), mass=np.zeros((3, 1)), dx=[0.0], dy=[0.0]), r"must be \(k \+ 1, n\)"),
    (dict(times=(1.0,), mass=np.zeros((2, 2)), dx=[0.0], dy=[0.0]), r"dx has shape \(1,\)"),
    (dict(times=(1.0,), mass=[[0.0], [-10.0]], dx=[0.0], dy=[0.0]),
     r"(?s)LoadSchedule\.mass = .* out of range"),
])
def test_a_bad_schedule_is_refused_naming_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        S.LoadSchedule(**kw)


def test_a_schedule_off_the_floor_or_outside_the_ride_is_refused():
    ok = dict(mass=[[0.0], [80.0]], dy=[0.0])
    with pytest.raises(ValueError, match=r"load_change\.schedule\.dx = .* out of range"):
        S.simulate(P.Params(), R.Step(), load_change=S.LoadSchedule(times=(0.5,), dx=[5.0], **ok),
                   duration=1.0)
    with pytest.raises(ValueError, match=r"switch time 3\.0 s must lie inside the ride"):
        S.simulate(P.Params(), R.Step(), load_change=S.LoadSchedule(times=(3.0,), dx=[0.0], **ok),
                   duration=1.0)


@pytest.mark.slow  # suite time (37 s of compiling); the design problem's gradient checks cover
# the loop's reverse-mode rule, this one the schedule's own leaves
def test_the_ride_is_differentiable_in_the_scheduled_masses_and_points():
    """Reverse mode through three stretches: the gradient of a_w and of the last stroke with
    respect to the joining mass and its position, against central differences (float64)."""
    params = P.set_path(P.Params(), "air_spring.damping", jnp.asarray(2000.0))

    def f(m, x):
        sched = S.LoadSchedule(times=(0.3, 0.6), mass=jnp.stack([
            jnp.zeros(2), jnp.stack([m, 0.0]), jnp.stack([m, 50.0])]),
            dx=jnp.stack([x, -0.5]), dy=jnp.asarray([0.2, 0.3]))
        traj = S.simulate(params, R.WattHump(start=1.0), Passive(), duration=1.0,
                          load_change=sched, unroll=1)
        return S.ride_metrics(traj)["a_w"] + 10.0 * traj.stroke[-1, 0]

    m0, x0 = jnp.asarray(90.0), jnp.asarray(0.4)
    g = jax.grad(f, argnums=(0, 1))(m0, x0)
    for i, (v, h) in enumerate(((m0, 1e-3), (x0, 1e-5))):
        args = [m0, x0]
        args[i] = v + h
        up = f(*args)
        args[i] = v - h
        fd = (up - f(*args)) / (2 * h)
        assert float(g[i]) == pytest.approx(float(fd), rel=1e-5), i
