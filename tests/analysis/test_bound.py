"""The non-causal bound: a controller's commands replayed as a schedule are its ride; the knot
schedule is linear interpolation; the optimizer improves on the replayed design inside every
limit."""

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import ambujax as aj
from ambujax import design as D
from ambujax.analysis import bound as B
from ambujax.analysis import optimize as O
from ambujax.controllers.output_feedback import default_gain

KW = dict(duration=1.5, dt=2e-3)


@pytest.fixture(scope="module")
def problem():
    space = D.design_space(controller="sof")
    return D.make_problem(space, (D.Scenario("watt", 20.0), D.Scenario("step", 20.0, "table5")),
                          objective="a_w", margin=0.01, **KW)


def _design(problem):
    z = problem.space.initial()
    return problem.space.params(z), problem.space.controller(z)


_EVAL = eqx.filter_jit(lambda pr, z: pr.evaluate(z))


def test_the_replayed_design_is_the_design(problem):
    """Started from a design, the bound's first point (knot = 1) is that design's ride in every
    scenario: the same objective, margins and metrics."""
    params, ctrl = _design(problem)
    bp = B.bound_problem(problem, knot=1, start=(params, ctrl))
    obj_b, _, aux_b = _EVAL(bp, bp.space.initial())
    obj_d, _, aux_d = eqx.filter_jit(lambda pr, p, c: pr.evaluate_design(p, c))(
        problem, params, ctrl)
    assert float(obj_b) == pytest.approx(float(obj_d), rel=1e-12)
    for k in ("g_true", "a_w", "max_stroke", "max_force_cmd"):
        np.testing.assert_allclose(np.asarray(aux_b[k]), np.asarray(aux_d[k]), rtol=1e-10,
                                   atol=1e-12)
    # The hardware variables start at the design's values.
    got = bp.space.vehicle.values(bp.space.initial()["vehicle"])
    assert float(got["air_spring.volume"]) == pytest.approx(float(params.air_spring.volume))


def test_the_knot_schedule_is_linear_interpolation(problem):
    bp = B.bound_problem(problem, knot=7)
    n, k = problem.n_steps, bp.space.n_knots
    assert (k - 1) * 7 >= n - 1 > (k - 2) * 7
    u = np.random.default_rng(0).normal(size=(2, k, 4))
    z = {**bp.space.initial(), B.SCHEDULE: jnp.asarray(u)}
    ff = np.asarray(bp.space.feedforward(z))
    assert ff.shape == (2, n, 4)
    t = np.arange(n)
    for s in range(2):
        for m in range(4):
            ref = np.interp(t, 7 * np.arange(k), u[s, :, m]) * bp.space.force_scale
            np.testing.assert_allclose(ff[s, :, m], ref, rtol=1e-12, atol=1e-9)
    # Fitting the knots to a schedule that is piecewise linear on them gives them back.
    np.testing.assert_allclose(B._fit_knots(ff, 7, n) / bp.space.force_scale, u, atol=1e-9)


def test_the_bound_beats_the_design_inside_every_limit(problem):
    """A few iterations of the design optimizer on the schedule, from the replay of the default
    skyhook-like output feedback: the answer holds every limit with the margin and its objective
    is lower than the design's."""
    params, ctrl = _design(problem)
    bp = B.bound_problem(problem, knot=5, start=(params, ctrl))
    obj0 = float(_EVAL(bp, bp.space.initial())[0])
    settings = dataclasses.replace(O.ALSettings(), learning_rate=0.01, inner=5)
    res = O.optimize(bp, max_iter=12, settings=settings)
    assert res.final["margin_met"]
    assert res.final["objective"] < 0.9 * obj0
    assert "schedule.max_force" in res.history[-1]["design"]


@pytest.mark.parametrize("knot, words", [(0, "knot = 0"), (2.5, "whole number"),
                                         (10 ** 6, "not shorter than the ride")])
def test_a_bad_knot_is_refused(problem, knot, words):
    with pytest.raises(ValueError, match=words):
        B.bound_problem(problem, knot=knot)


def test_a_feedforward_of_the_wrong_shape_is_refused(problem):
    params, ctrl = _design(problem)
    with pytest.raises(ValueError, match=r"feedforward has shape \(2, 10, 4\)"):
        problem.evaluate_design(params, ctrl, jnp.zeros((2, 10, 4)))
