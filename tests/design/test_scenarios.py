"""Scenarios: the run-up before a step or a hump moves the feature along the road, nothing
else; a bad run-up is refused naming the field."""

import jax
import numpy as np
import pytest

from ambujax import design as D
from ambujax import params as P
from ambujax.analysis import optimize as O
from ambujax.road import wheel_inputs


@pytest.mark.parametrize("road", ["step", "watt"])
def test_the_lead_shifts_the_feature_along_the_road(road):
    """The road under the four wheels with a 4 m run-up is the default (1 m) road 3 m later,
    and a random road ignores the run-up."""
    wheelbase = float(P.Params().geometry.wheelbase)
    v = 20.0 / 3.6
    batch = D.scenario_batch((D.Scenario(road, 20.0), D.Scenario(road, 20.0, lead_m=4.0),
                              D.Scenario("iso8608:C", 60.0, lead_m=4.0),
                              D.Scenario("iso8608:C", 60.0)))
    t = np.arange(0.0, 3.0, 1e-3)

    def under(i, speed):
        r = jax.tree_util.tree_map(lambda x: x[i], batch.road)
        return np.asarray(wheel_inputs(r, speed, wheelbase, t))

    base, late = under(0, v), under(1, v)
    k = round(3.0 / v / 1e-3)  # 3 m at 20 km/h: 540 samples
    np.testing.assert_allclose(late[k:], base[:len(t) - k], atol=1e-12)
    assert np.all(late[:int(3.9 / v / 1e-3)] == 0.0)  # flat until 4 m
    np.testing.assert_array_equal(under(2, 60 / 3.6), under(3, 60 / 3.6))
    assert D.Scenario(road, 20.0, lead_m=4.0).name == f"{road}@20/nominal/lead 4 m"
    assert D.Scenario(road, 20.0).name == f"{road}@20/nominal"


def test_a_bad_lead_is_refused_naming_the_field(tmp_path):
    with pytest.raises(ValueError, match=r"Scenario\.lead_m"):
        D.Scenario("watt", 20.0, lead_m=-1.0)
    cfg = {"optimize": {"controller": "passive", "max_iter": 1},
           "scenario": [{"road": "watt", "speed_kmh": 20, "lead_m": -2.0}]}
    with pytest.raises(ValueError, match=r"\[\[scenario\]\] #1 lead_m"):
        O.problem_from_config(cfg)
