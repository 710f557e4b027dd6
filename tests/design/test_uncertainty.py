"""The uncertainty set: the draw stays inside its ranges and conserves mass, the batch rides are
the rides one would simulate by hand, and the objective is the statistic it names."""

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from ambujax import design as D
from ambujax import params as P
from ambujax import simulation as S
from ambujax.analysis import optimize as O
from ambujax.design import uncertainty as U
from ambujax.road import Composite, ISO8608, Step, WattHump


def test_the_draw_is_seeded_and_inside_its_ranges():
    u = U.UncertaintySet(cases=40, seed=3, payload=(50.0, 300.0), person=(60.0, 90.0),
                         changes=(1.0, 2.0, 3.0), stiffness=(0.8, 1.2), bias=0.5)
    a, b = U.sample(u, 3), U.sample(u, 3)
    np.testing.assert_array_equal(a.schedule_mass, b.schedule_mass)
    assert not np.array_equal(a.schedule_mass, U.sample(
        U.UncertaintySet(**{**u.__dict__, "seed": 4}), 3).schedule_mass)
    g = P.Params().geometry
    assert np.all((a.start_mass >= 50.0) & (a.start_mass <= 300.0))
    assert np.all(np.abs(a.schedule_dx) <= 0.5 * float(g.avi_length))
    assert np.all(np.abs(a.schedule_dy) <= 0.5 * float(g.avi_width))
    assert np.all((a.stiffness >= 0.8) & (a.stiffness <= 1.2))
    assert np.all(np.abs(a.bias) <= 0.5 * np.asarray(U.SENSOR_ERRORS.bias) + 1e-15)
    assert np.all(a.schedule_mass >= 0.0)
    np.testing.assert_array_equal(a.road_index, np.arange(40) % 3)
    assert {e for ev in a.events for e in ev} == set(U.EVENTS)
    for i in range(u.cases):
        m = a.schedule_mass[i]
        assert m[0, 0] == a.start_mass[i] and np.all(m[0, 1:] == 0.0)
        for j, e in enumerate(a.events[i]):
            change = m[j + 1] - m[j]
            if e == "join":  # a person of the range appears at point j + 1, nothing else moves
                assert 60.0 <= change[j + 1] <= 90.0 and np.sum(np.abs(change)) == change[j + 1]
            elif e == "move":  # what leaves the start point arrives at point j + 1
                assert change[j + 1] == pytest.approx(-change[0]) and change[0] <= 0.0
            else:  # a person (or what is left of the payload) leaves
                assert change[0] <= 0.0 and np.all(change[1:] == 0.0)


@pytest.mark.slow  # one of the suite's heaviest (pytest -m slow runs it)
def test_the_batch_rides_are_the_cases_simulated_by_hand_and_the_objective_is_the_worst():
    """Two sampled cases beside one nominal scenario: each ride's a_w and peak stroke equal a
    direct `simulate` of the drawn case (payload levelled at point 0 of its schedule, the rate
    factor, the bias), and the objective is the largest comfort ratio."""
    u = U.UncertaintySet(cases=2, seed=5, changes=(0.3, 0.6), statistic="worst")
    scen = (D.Scenario("watt", 20.0),)
    space = D.design_space(controller="skyhook")
    prob = D.make_problem(space, scen, duration=1.0, objective="a_w", uncertainty=u)
    assert len(prob.names) == 3 and prob.names[1].startswith("case 01: watt@20")
    z = space.initial()
    obj, g, aux = D.evaluate._FORWARD(prob, z)
    assert g.shape == (3, len(D.CONSTRAINTS))
    assert float(obj) == pytest.approx(float(np.max(aux["comfort"])), rel=1e-14)
    cases = U.sample(u, 1, space.base)
    params, ctrl = space.params(z), space.controller(z)
    road = Composite((Step(height=0.0, start=1.0), WattHump(height=0.1, start=1.0),
                      ISO8608(g_d_n0=0.0, seed=0)))
    for c in range(2):
        p = P.set_path(params, "air_spring.stiffness_factor", jnp.asarray(cases.stiffness[c]))
        sched = S.LoadSchedule(times=u.changes, mass=cases.schedule_mass[c],
                               dx=cases.schedule_dx[c], dy=cases.schedule_dy[c])
        traj = S.simulate(p, road, ctrl, speed=20.0 / 3.6, duration=1.0, load_change=sched,
                          noise=S.SensorNoise(bias=cases.bias[c]))
        m = S.ride_metrics(traj)
        assert float(aux["a_w"][1 + c]) == pytest.approx(float(m["a_w"]), rel=1e-10)
        assert float(aux["max_stroke"][1 + c]) == pytest.approx(float(m["max_stroke"]), rel=1e-10)
    # One ride of the batch on its own (`Problem.select`): the same ride, its own reference,
    # its load schedule, and its comfort ratio as the objective.
    one = prob.select([2])
    assert one.names == (prob.names[2],)
    obj1, g1, aux1 = D.evaluate._FORWARD(one, z)
    assert float(aux1["a_w"][0]) == pytest.approx(float(aux["a_w"][2]), rel=1e-12)
    assert float(obj1) == pytest.approx(float(aux["comfort"][2]), rel=1e-12)
    np.testing.assert_allclose(np.asarray(g1[0]), np.asarray(g[2]), rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match=r"select: ride indices \[3\] are not in 0 \.\.\. 2"):
        prob.select([3])


@pytest.mark.parametrize("table, match", [
    ({"cases": 0}, r"uncertainty cases"),
    ({"payload": [300.0, 100.0]}, r"payload = \[300\.0, 100\.0\]: the high end"),
    ({"stiffness": [-0.1, 1.3]}, r"uncertainty stiffness\[0\]"),
    ({"changes": [3.0, 2.0]}, r"strictly increasing"),
    ({"statistic": "median"}, r"uncertainty statistic"),
    ({"cases": 4, "spread": 1.0}, r"\[uncertainty\]: unknown key\(s\) spread"),
])
def test_a_bad_uncertainty_table_is_refused_naming_the_key(table, match):
    with pytest.raises(ValueError, match=match):
        O.uncertainty_of({"uncertainty": table})


def test_the_study_file_reads_as_its_comments_say():
    study = Path(__file__).resolve().parents[2] / "studies" / "uncertainty.toml"
    u = O.uncertainty_of(O.load_config(study))
    assert (u.cases, u.payload, u.stiffness, u.statistic) == (24, (0.0, 400.0), (0.7, 1.3),
                                                                "worst")
