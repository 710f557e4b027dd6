"""The validation layer: the dt rule against an independent eigen-solve and a convergence
reference, traced parameters that break a rule give failed rides, failed rides give NaN (never
numbers that read as comfort), and the command line reports them as failures."""

import json
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import ambujax as aj
from ambujax import cli, comfort
from ambujax import model as M
from ambujax import params as P
from ambujax import simulation as S
from ambujax import validation as V

SPEED = 20.0 / 3.6


def _with(path, value, params=None):
    return eqx.tree_at(path, P.Params() if params is None else params, jnp.asarray(value))


@pytest.mark.parametrize("config", ["isolated", "nonisolated"])
@pytest.mark.parametrize("k_tyre", [446e3, 4e7])
def test_fastest_frequency_is_the_highest_natural_frequency(config, k_tyre):
    params = _with(lambda p: p.tyres.k_rear, k_tyre)
    model = M.build_model(params, config)
    w2 = scipy.linalg.eigh(np.asarray(model.stiffness), np.asarray(model.mass),
                           eigvals_only=True)
    f_ref = max(np.sqrt(w2.max()) / (2 * np.pi), V.FILTER_FREQUENCY)
    assert float(V.fastest_frequency(params, config)) == pytest.approx(f_ref, rel=1e-9)
    assert V.max_dt(params, config) == pytest.approx(1 / (V.SAMPLES_PER_PERIOD * f_ref),
                                                     rel=1e-9)


def test_paper_vehicle_limit_and_the_filters_part():
    # The rear wheel hop (tyre 446 kN/m + spring 88 kN/m on 60 kg) is the fastest mode, 15 Hz;
    # the weighting filters' part is Wk's a-v transition, 12.5 Hz (ISO 2631-1 Table 3).
    assert V.FILTER_FREQUENCY == 12.5
    assert 1e3 * V.max_dt(P.Params(), "isolated") == pytest.approx(6.65, abs=0.01)


def test_metrics_at_the_dt_limit_agree_with_a_fine_reference():
    params = P.Params()
    limit = V.max_dt(params, "nonisolated")
    road = aj.Step(start=0.5)

    def a_w(dt):
        traj = aj.simulate(params, road, config="nonisolated", speed=SPEED, duration=3.0, dt=dt)
        return float(aj.ride_metrics(traj)["a_w"])

    # The step is the most broadband input; 1.5 % is the accuracy the rule is set for
    # (validation module docstring: within 1.1 % at 7 ms on 5 s rides).
    assert a_w(limit) == pytest.approx(a_w(1e-4), rel=0.015)


def test_coarse_dt_is_refused_or_warned_about():
    with pytest.raises(ValueError, match=r"dt = 0.02 s is too coarse .* dt <= 0.00665 s"):
        aj.simulate(P.Params(), aj.Step(), duration=1.0, dt=0.02)
    with pytest.warns(V.CoarseSampleWarning, match="running it anyway"):
        traj = aj.simulate(P.Params(), aj.Step(), duration=1.0, dt=0.02, allow_coarse_dt=True)
    assert int(traj.status) == S.STATUS_OK


def _status_and_metrics(path, value, **kw):
    """Simulate with one parameter *traced* (inside jit): no concrete check can see it."""
    def run(v):
        traj = aj.simulate(_with(path, v), aj.WattHump(), aj.Skyhook(1000.0), speed=SPEED,
                           duration=0.5, **kw)
        return traj.status, aj.ride_metrics(traj)

    return jax.jit(run)(jnp.asarray(value))


def test_traced_parameters_that_break_a_rule_fail_the_ride():
    status, metrics = _status_and_metrics(lambda p: p.air_spring.volume, -1e-3)
    assert int(status) == S.STATUS_INVALID
    assert all(np.isnan(float(v)) for v in metrics.values())
    assert "invalid parameters" in S.status_message(status)
    status, metrics = _status_and_metrics(lambda p: p.tyres.k_rear, 4e7)  # wheel hop 130 Hz
    assert int(status) == S.STATUS_COARSE_DT
    assert all(np.isnan(float(v)) for v in metrics.values())
    # The same values, concrete, are refused before anything runs.
    with pytest.raises(ValueError, match=r"air_spring.volume = -0.001 is out of range"):
        aj.simulate(_with(lambda p: p.air_spring.volume, -1e-3), aj.WattHump(), duration=0.5)
    with pytest.raises(ValueError, match=r"too coarse for this vehicle: its fastest mode is 13"):
        aj.simulate(_with(lambda p: p.tyres.k_rear, 4e7), aj.WattHump(), duration=0.5)
    # A legal traced value is an ordinary ride.
    status, metrics = _status_and_metrics(lambda p: p.air_spring.volume, 7e-3)
    assert int(status) == S.STATUS_OK and np.isfinite(float(metrics["a_w"]))


def test_failed_ride_has_nan_metrics_never_zero():
    # An unstable sampled skyhook (c dt / m far above 2) blows up to inf/NaN: before, the roots
    # of the metrics turned the NaN into a_w = 0 ("not uncomfortable").
    traj = aj.simulate(P.Params(), aj.Step(), aj.Skyhook(1e7), speed=SPEED, duration=1.0,
                       saturation=False)
    assert int(traj.status) in (S.STATUS_NONFINITE, S.STATUS_DIVERGED)
    metrics = aj.ride_metrics(traj)
    assert all(np.isnan(float(v)) for v in metrics.values()), metrics
    assert np.isnan(float(comfort.rms(jnp.array([0.1, jnp.nan])))) and \
        np.isnan(float(comfort.vdv(jnp.array([jnp.nan]), 1e-3)))
    assert float(comfort.rms(jnp.zeros(4))) == 0.0  # a quiet signal is still 0, not NaN


def test_cli_reports_a_failed_ride_as_a_failure(capsys, tmp_path):
    # A 50 m cliff in a CSV road: the linear model's displacements leave its range (diverged).
    road = tmp_path / "cliff.csv"
    road.write_text("x,z_left,z_right\n0,0,0\n1,0,0\n1.01,50,50\n100,50,50\n")
    code = cli.main(["simulate", "--road", str(road), "--duration", "1", "--json", "--out",
                     str(tmp_path)])
    captured = capsys.readouterr()
    assert code == cli.EXIT_FAILED_RIDE
    res = json.loads(captured.out)  # strict JSON: no bare NaN
    assert res["status"] == "diverged" and "exceeded" in res["reason"]
    assert res["a_w"] is None and res["vdv"] is None and res["comfort_class"] is None
    # Its limits are not "held": no margins, limits_ok false.
    assert res["limits_ok"] is False
    assert all(v["margin_pct"] is None and v["value"] is None for v in res["limits"].values())
    # One line says the ride failed and why (status lines of the compile may come before it).
    lines = captured.err.strip().splitlines()
    assert "the ride failed" in lines[-1] and sum("failed" in x for x in lines) == 1
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written["status"] == res["status"] and written["a_w"] is None
    assert not (tmp_path / "trajectory.csv").exists()


def test_design_space_bounds_are_checked_against_the_physics():
    from ambujax import design as D
    from ambujax.design import Variable, default_variables, design_space

    bad = (*default_variables(), Variable("suspension.k_front", -1e3, 1e5, 24e3, "linear", "N/m"))
    with pytest.raises(ValueError, match=r"suspension.k_front at its lower bound -1000.0 .* "
                                         r"suspension.k_front = -1000.0 is out of range"):
        D.make_problem(design_space(bad), duration=0.5)
    stiff = (*default_variables(), Variable("tyres.k_rear", 1e5, 1e8, 446e3, "log", "N/m"))
    with pytest.raises(ValueError, match=r"tyres.k_rear at its upper bound .* too coarse"):
        D.make_problem(design_space(stiff), duration=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        design_space().check(loads=P.LOAD_CASES, dt=1e-3)  # the default space is physical
