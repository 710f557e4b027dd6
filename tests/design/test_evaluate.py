"""The design package: one table of constraints, one namespace of design variables."""

from __future__ import annotations

import equinox as eqx
import numpy as np
import pytest

from ambujax import controllers
from ambujax import design as D
from ambujax import params as P
from ambujax.simulation import METRICS


def test_every_constraint_limits_a_metric_of_its_own_unit():
    """A limit is a parameter of `Params` in the unit of the metric it bounds, so a margin
    ``1 − metric / limit`` is dimensionless."""
    for c in D.CONSTRAINTS:
        assert c.metric in METRICS, c
        assert P.field_info(c.limit)["unit"] == METRICS[c.metric][0], c
        assert c.margin.startswith("margin_"), c
    assert D.CONSTRAINT_NAMES == tuple(c.name for c in D.CONSTRAINTS)
    # The optimizer's columns: the peaks (smoothed) first, then the random-road limits.
    no_signal = [c.signal is None for c in D.CONSTRAINTS]
    assert no_signal == [c.random_only for c in D.CONSTRAINTS] and no_signal == sorted(no_signal)


def test_names_resolve_to_one_thing():
    assert D.resolve("air_spring.volume", "mrac") == ("param", "air_spring.volume")
    assert D.resolve("mrac.lam", "mrac") == ("controller", "lam")
    assert D.resolve("skyhook.gain", "skyhook") == ("controller", "gain")
    with pytest.raises(ValueError, match=r"'skyhook\.gain' is a tunable of the controller "
                                         r"'skyhook', but the controller here is 'lqr'"):
        D.resolve("skyhook.gain", "lqr")
    with pytest.raises(ValueError, match=r"unknown design variable 'air_spring\.colour'"):
        D.resolve("air_spring.colour", "mrac")
    # Every parameter path and every tunable of every registered controller resolves.
    for name in P.leaf_names():
        assert D.resolve(name, "passive") == ("param", name)
    for cname in controllers.names():
        for t in controllers.get(cname).tunables:
            assert D.resolve(f"{cname}.{t.name}", cname) == ("controller", t.name)


@pytest.mark.parametrize("name", ["passive", "skyhook", "pole", "lqr", "mrac"])
def test_default_space_starts_at_the_declared_defaults(name):
    """A default design space's initial values are the tunables' declared defaults and the
    paper's hardware; its controller is the registry's own build."""
    space = D.design_space(controller=name)
    values = space.values(space.initial())
    spec = controllers.get(name)
    for t in spec.design_tunables():
        np.testing.assert_allclose(values[f"{name}.{t.name}"], t.default, rtol=1e-12)
    np.testing.assert_allclose(values["air_spring.volume"], P.Params().air_spring.volume,
                               rtol=1e-12)
    assert type(space.controller(space.initial())) is spec.cls
    units = {v.name: v.unit for v in space.variables}
    assert units["air_spring.volume"] == P.field_info("air_spring.volume")["unit"] == "m³"


_EVALUATE = eqx.filter_jit(lambda problem, z: problem.evaluate(z))
"""`Problem.evaluate`, compiled once per problem structure for the tests of this module."""


def test_the_objective_is_a_documented_weighting_of_comfort_ratios():
    """`objective` weights the comfort ratios to the non-isolated ride: the composite is their
    mean (the default), ``"a_w"`` the pelvis a_w ratio alone, a dict its weighted
    mean; every choice is checked before any compute."""
    import dataclasses

    scenarios = (D.Scenario("step", 20.0, "nominal"),)
    space = D.design_space(controller="skyhook")
    z = space.initial()
    base = D.make_problem(space, scenarios, duration=2.0, dt=2e-3)
    # One compilation (the weights are static): a weighting of all three ratios with distinct
    # weights. The named objectives are such weightings ("comfort" all three at 1, "a_w" the
    # pelvis alone), checked below as weights without compiling each.
    prob = dataclasses.replace(base, objective=D.objective_weights(
        {"a_w": 3.0, "vdv": 1.0, "a_w_head": 0.5}))
    j, _, aux = _EVALUATE(prob, z)
    ref = prob.reference
    ratios = {k: float(aux[k][0] / ref[k][0]) for k in D.COMFORT}
    assert len(set(ratios.values())) == 3
    expect = (3 * ratios["a_w"] + ratios["vdv"] + 0.5 * ratios["a_w_head"]) / 4.5
    assert float(j) == pytest.approx(expect, rel=1e-12)
    assert D.make_problem(space, scenarios, duration=2.0, dt=2e-3).objective == \
        D.objective_weights("comfort")  # the default
    assert D.objective_weights() == (("a_w", 1.0), ("vdv", 1.0), ("a_w_head", 1.0))
    assert D.objective_weights("a_w") == D.objective_weights({"a_w": 1.0}) == (("a_w", 1.0),)
    for bad, match in (("comfrt", r"objective = 'comfrt' is unknown; choose one of 'comfort', "
                                  r"'a_w'"),
                       ({"a_w": -1.0}, r"objective weight a_w = -1.0 must be a finite number "
                                       r">= 0"),
                       ({"peak_acc": 1.0}, r"objective weight 'peak_acc' is not a comfort "
                                           r"metric"),
                       ({"a_w": 0.0}, r"sum to 0")):
        with pytest.raises(ValueError, match=match):
            D.make_problem(space, scenarios, duration=2.0, objective=bad)


def test_a_required_margin_shifts_every_constraint_and_the_feasibility():
    """``margin = m`` asks every limit to keep m of itself free: the optimizer's constraints
    move by exactly m, the true values do not, and the design check reports both."""
    import dataclasses

    # The objective test's problem: its compiled reference and evaluation are reused.
    scenarios = (D.Scenario("step", 20.0, "nominal"),)
    space = D.design_space(controller="skyhook")
    z = space.initial()
    base = D.make_problem(space, scenarios, duration=2.0, dt=2e-3)
    _, g0, aux0 = _EVALUATE(base, z)
    _, g1, aux1 = _EVALUATE(dataclasses.replace(base, margin=0.01), z)
    np.testing.assert_allclose(np.asarray(g1 - g0), 0.01, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(np.asarray(aux1["g_true"]), np.asarray(aux0["g_true"]))
    np.testing.assert_allclose(np.asarray(aux1["g_design"] - aux1["g_true"]), 0.01, atol=1e-15)
    worst = float(np.max(np.asarray(aux0["g_true"])))  # the default skyhook: inside the limits
    tight = dataclasses.replace(base, margin=-worst + 1e-3)
    check = D.final_check(tight, z)
    assert check["all_satisfied"] and not check["margin_met"]
    assert check["margin_required"] == pytest.approx(-worst + 1e-3)
    with pytest.raises(ValueError, match=r"margin = 0\.7 is out of range"):
        D.make_problem(space, scenarios, duration=2.0, margin=0.7)
    from ambujax.analysis import optimize as O

    with pytest.raises(ValueError, match=r"\[optimize\] margin = -0\.01 is out of range"):
        O.problem_from_config({"optimize": {"margin": -0.01}})
