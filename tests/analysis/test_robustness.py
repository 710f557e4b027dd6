"""The robustness check: its cases, each ride against a direct simulation, the margins."""

import dataclasses

import numpy as np
import pytest

import ambujax as aj
from ambujax import design as D
from ambujax.analysis import robustness as R
from ambujax.report import fmt
from ambujax.design.evaluate import ride_outputs


def test_the_cases_cover_noise_mass_and_speed():
    cases = R.cases()
    names = [c.name for c in cases]
    assert len(set(names)) == len(names) == 6 + 3 * 2 + 5 * 2
    assert sum(c.noise for c in cases) == len(D.DEFAULT_SCENARIOS)
    assert {c.mass_factor for c in cases} == {0.8, 1.0, 1.2}
    assert sorted({c.scenario.speed_kmh for c in cases if c.scenario.road == "watt"}) == [
        10.0, 15.0, 20.0, 30.0, 40.0]


@pytest.mark.slow  # one of the suite's heaviest (pytest -m slow runs it)
def test_each_case_is_the_ride_it_names(monkeypatch):
    """Every case against an independent simulation of the same ride: the heavier compartment
    (mass and inertias x1.2, the controller unchanged), the noisy sensors, another speed; the a_w
    cut against the non-isolated ride; the r.m.s. limit only on random roads."""
    monkeypatch.setattr(R, "HUMP_SPEEDS_KMH", (30.0,))
    params = aj.Params()
    ctrl = aj.Skyhook(3000.0)
    scen = (D.Scenario("watt", 20.0), D.Scenario("iso8608:C", 60.0))
    kw = dict(duration=3.0, dt=2e-3)
    rows = {r["case"]: r for r in R.robustness_check(params, ctrl, scenarios=scen, **kw)}
    assert len(rows) == 2 + 2 * 2 + 2

    def direct(p, road, speed_kmh, noise=None):
        tr = aj.simulate(p, road, ctrl, speed=speed_kmh / 3.6, noise=noise, **kw)
        ref = aj.simulate(p, road, aj.Passive(), config="nonisolated", speed=speed_kmh / 3.6,
                          **kw)
        out, base = ride_outputs(tr, p), ride_outputs(ref, p)
        return float(out["a_w"]), 100 * (1 - float(out["a_w"]) / float(base["a_w"])), out

    c = params.compartment
    heavy = dataclasses.replace(params, compartment=dataclasses.replace(
        c, mass=1.2 * c.mass, i_yy=1.2 * c.i_yy, i_xx=1.2 * c.i_xx))
    hump = aj.WattHump(height=0.1, start=1.0)
    for name, (p, road, v, noise) in {
            "watt@20/nominal mass x1.2": (heavy, hump, 20.0, None),
            "watt@20/nominal noise": (params, hump, 20.0, R.NOISE),
            "watt@30/table5": (aj.table5(params), hump, 30.0, None)}.items():
        a_w, cut, out = direct(p, road, v, noise)
        assert rows[name]["a_w"] == pytest.approx(a_w, rel=1e-9), name
        assert rows[name]["reduction_a_w_pct"] == pytest.approx(cut, rel=1e-9), name
        assert rows[name]["margins"]["stroke"] == pytest.approx(float(out["margin_stroke"]),
                                                                rel=1e-9), name
        assert rows[name]["margins"]["rms_force"] is None
    assert rows["watt@20/nominal noise"]["a_w"] != rows["watt@20/nominal mass x1.2"]["a_w"]
    random_row = rows["iso8608:C@60/nominal noise"]
    assert random_row["margins"]["rms_force"] is not None
    s = R.summary(list(rows.values()))
    worst = min(rows.values(), key=lambda r: r["worst_margin"])
    assert s["worst_case"] == worst["case"]
    assert s["all_limits_held"] == all(r["worst_margin"] >= 0 for r in rows.values())
    assert "| watt@30/table5 |" in R.markdown(list(rows.values()))
    broken = [r for r in rows.values() if not r["limits_held"]]
    text = R.report_text(list(rows.values()))
    if broken:
        assert text.startswith(f"Limits broken in {len(broken)} of {len(rows)} cases")
        for name, v in s["per_limit"].items():
            label = D.constraint(name).label
            assert (f"the {label} (margin {fmt.margin_pct(v['worst_margin'])}" in text) == (
                v["worst_margin"] < 0)
    else:
        assert text.startswith(f"Every limit held in all {len(rows)} cases")
