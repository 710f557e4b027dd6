"""Designs side by side (`ambujax.report.compare`, `DesignSpace.without_adaptation`,
`ambujax.design.check_design`) and the one way numbers and margins are written
(`ambujax.report.fmt`)."""

import numpy as np
import pytest

import ambujax as aj
from ambujax import controllers
from ambujax import design as D
from ambujax.report import compare as CMP
from ambujax.report import fmt, plots


def test_margins_and_quantities_are_written_one_way():
    assert fmt.margin_pct(0.01) == "+1.0 %"
    assert fmt.margin_pct(-0.317) == "−31.7 %"
    assert fmt.margin_pct(float("nan")) == "—" and fmt.margin_pct(None) == "—"
    assert fmt.quantity(0.07425, "m") == "74.25 mm"  # lengths in mm
    assert fmt.quantity(1488.0, "N") == "1488 N"
    assert fmt.quantity(67308618.563, "N/m") == "6.731e+07 N/m"
    assert fmt.number(960.6928) == "960.7"


@pytest.fixture(scope="module")
def problem():
    space = D.design_space(controller="sof_mrac")
    scenarios = (D.Scenario("watt", 20.0), D.Scenario("iso8608:C", 60.0))
    return D.make_problem(space, scenarios, duration=3.0, margin=0.01)


def test_adaptation_off_is_the_baseline_alone(problem):
    """sof_mrac with every rate 0 learns nothing: its rides are the output feedback's with the
    same gain, to rounding."""
    space = problem.space
    z = space.initial()
    params, ctrl = space.without_adaptation(z)
    assert all(float(np.max(np.abs(getattr(ctrl, g)))) == 0.0
               for g in ("gamma_x", "gamma_r", "gamma_theta"))
    off = D.check_design(problem, params, ctrl)
    gain = space.values(z)["sof_mrac.gain"]
    sof = D.check_design(problem, params, controllers.get("sof").make(params, {"gain": gain}))
    np.testing.assert_allclose(off["per_scenario"]["a_w"], sof["per_scenario"]["a_w"],
                               rtol=1e-10)
    adapting = D.check_design(problem, space.params(z), space.controller(z))
    assert not np.allclose(adapting["per_scenario"]["a_w"], off["per_scenario"]["a_w"],
                           rtol=1e-6)
    with pytest.raises(ValueError, match="no adaptation rates"):
        D.design_space(controller="skyhook").without_adaptation(
            D.design_space(controller="skyhook").initial())


def test_closest_ride_per_limit_and_the_words(problem):
    """The paper's MRAC breaks the stroke limit on the hump; the table and the sentence say so
    with the value, the rating and the margin computed from them."""
    base = problem.space.base
    check = D.check_design(problem, base, controllers.get("mrac").make(base))
    rows = CMP.worst_limits(problem, check, base, problem.names)
    by = {r["name"]: r for r in rows}
    stroke = by["stroke"]
    assert stroke["limit"] == pytest.approx(float(base.motor.stroke_limit))
    i = problem.names.index(stroke["scenario"])
    assert stroke["value"] == pytest.approx(float(check["per_scenario"]["max_stroke"][i]))
    assert stroke["margin"] == pytest.approx(1 - stroke["value"] / stroke["limit"])
    assert stroke["margin"] == pytest.approx(
        min(1 - check["per_scenario"]["max_stroke"] / stroke["limit"]))
    assert by["rms_force"]["scenario"] == "iso8608:C@60/nominal"  # random roads only
    words = CMP.limits_words("The paper's design", rows, 0.01)
    if stroke["margin"] < 0:
        assert "breaks" in words and "AVI stroke" in words
        assert fmt.margin_pct(stroke["margin"]) in words
        assert "⚠ **over**" in CMP.limits_table({"paper": rows}, 0.01)
    else:
        assert "keeps every limit" in words


def test_time_history_figure_says_what_it_shows(problem, tmp_path):
    space = problem.space
    z = space.initial()
    trajs = {"non-isolated": CMP.rides(problem, space.params(z), aj.Passive(), "nonisolated"),
             "initial": D.check_design(problem, space.params(z),
                                       space.controller(z))["trajectories"]}
    fig = CMP.time_history_figure(problem, trajs, problem.names)
    assert plots.figure_problems(fig) == []
    # The limits are drawn where the ratings are.
    stroke_ax = fig.get_axes()[1 * 2]  # row 1 (stroke), first column
    ys = {round(float(line.get_ydata()[0]), 6) for line in stroke_ax.get_lines()
          if line.get_label() == "limit"}
    assert ys == {round(1e3 * float(space.base.motor.stroke_limit), 6)}
    assert len(fig.get_axes()) == 3 * 2  # three rows, two rides
