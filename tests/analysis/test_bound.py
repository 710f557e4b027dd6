"""The non-causal bound: a controller's commands replayed as a schedule are its ride; the knot
schedule is linear interpolation; the optimizer improves on the replayed design inside every
limit."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ambujax as aj
from ambujax import design as D
from ambujax.analysis import bound as B
from ambujax.analysis import optimize as O
from ambujax.design import evaluate

KW = dict(duration=1.5, dt=2e-3)


@pytest.fixture(scope="module")
def problem():
    space = D.design_space(controller="sof")
    return D.make_problem(space, (D.Scenario("watt", 20.0), D.Scenario("step", 20.0, "table5")),
                          objective="a_w", margin=0.01, **KW)


def _design(problem):
    z = problem.space.initial()
    return problem.space.params(z), problem.space.controller(z)


@pytest.mark.slow  # one of the suite's heaviest (pytest -m slow runs it)
def test_the_replayed_design_is_the_design(problem):
    """Started from a design, the bound's first point (knot = 1) is that design's ride in every
    scenario: the same objective, margins and metrics."""
    params, ctrl = _design(problem)
    bp = B.bound_problem(problem, knot=1, start=(params, ctrl))
    replay = D.final_check(bp, bp.space.initial())
    design = D.final_check(problem, problem.space.initial())
    assert replay["objective"] == pytest.approx(design["objective"], rel=1e-12)
    np.testing.assert_allclose(replay["margins"], design["margins"], rtol=1e-10, atol=1e-12)
    for k in ("a_w", "max_stroke", "max_force_cmd", "rms_force"):
        np.testing.assert_allclose(replay["per_scenario"][k], design["per_scenario"][k],
                                   rtol=1e-10, atol=1e-12)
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


@pytest.mark.slow  # one of the suite's heaviest (pytest -m slow runs it)
def test_the_bound_beats_the_design_inside_every_limit(problem):
    """A few iterations of the design optimizer on the schedule, from the replay of the default
    skyhook-like output feedback: the answer holds every limit with the margin and its objective
    is lower than the design's."""
    params, ctrl = _design(problem)
    bp = B.bound_problem(problem, knot=1, start=(params, ctrl))
    settings = dataclasses.replace(O.ALSettings(), learning_rate=0.01, inner=5)
    # The optimizer's gradient with respect to the schedule (and the hardware) along a random
    # direction against a central difference of the same Lagrangian (float64); both compiled
    # programs are the ones the optimizer runs below.
    state = O._init_state(bp, settings)
    lval, _, _, _, grad, finite = O._evaluate_step(bp, state)
    assert bool(finite)
    rng = np.random.default_rng(1)
    d = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.normal(size=np.shape(x))), state.z)

    def lagrangian(h):
        z = jax.tree_util.tree_map(lambda a, b: a + h * b, state.z, d)
        obj, g, _ = evaluate._FORWARD(bp, z)  # the final check's compiled forward
        return float(obj + O._lagrangian(g, state.multipliers, state.penalty))

    h = 1e-4
    fd = (lagrangian(h) - lagrangian(-h)) / (2 * h)
    ad = sum(float(jnp.vdot(a, b)) for a, b in zip(jax.tree_util.tree_leaves(grad),
                                                   jax.tree_util.tree_leaves(d)))
    assert ad == pytest.approx(fd, rel=1e-5)
    res = O.optimize(bp, max_iter=12, settings=settings)
    obj0 = res.history[0]["objective"]  # the replayed design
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


def test_the_report_compares_only_a_bound_of_the_same_problem(problem):
    """The optimized design's report sets the design beside a recorded bound when the bound is
    of the same problem and objective, and says what differs otherwise."""
    from ambujax.report.optimize import bound_text

    names = ["watt@20/nominal", "step@20/table5"]
    rows = {n: {"reduction_a_w_pct": 95.25 + i, "binding": "stroke"}
            for i, n in enumerate(names)}
    entry = {"objective_weights": {"a_w": 1.0}, "signature": B.signature(problem),
             "bound": {"objective": 0.0123, "scenarios": rows}}
    final = {"objective": 0.2, "per_scenario": {"reduction_a_w_pct": np.array([80.0, 85.0])}}
    text = "\n".join(bound_text(problem, final, names, {"results": {"a_w": entry}}, "b.json"))
    assert "| watt@20/nominal | 80.0 % | 95.2 % | stroke |" in text
    assert "| step@20/table5 | 85.0 % | 96.2 % | stroke |" in text
    assert "bound 0.0123" in text
    other = eqx.tree_at(lambda p: p.margin, problem, jnp.asarray(0.02))
    text = "\n".join(bound_text(other, final, names, {"results": {"a_w": entry}}, "b.json"))
    assert "computed for another problem (it differs in margin)" in text
    comfort = {**entry, "objective_weights": {"a_w": 1.0, "vdv": 1.0, "a_w_head": 1.0}}
    text = "\n".join(bound_text(problem, final, names, {"results": {"c": comfort}}, "b.json"))
    assert "holds no bound for this objective" in text


def test_the_preview_limited_bound_starts_when_the_road_can_be_known(problem):
    """`information_start` is the first sample at which the road `preview` metres ahead of the
    front axle is not flat: the features of the default scenarios begin 1 m into the ride, so
    sample floor((1 m - d) / (v dt)) + 1 (a reference from the scenario geometry alone), and 0
    once the look-ahead reaches the feature at the start. The mask zeroes the schedule before
    that sample and leaves it alone after."""
    v, dt = 20.0 / 3.6, problem.dt
    for d in (0.05, 0.35):  # not a whole number of samples from the feature
        first = B.information_start(problem, d)
        ref = int(np.floor((1.0 - d) / (v * dt))) + 1
        assert first.tolist() == [ref, ref]
    assert B.information_start(problem, 1.5).tolist() == [0, 0]
    bp = B.bound_problem(problem, knot=3, preview=0.3)
    first = int(B.information_start(problem, 0.3)[0])
    free = B.bound_problem(problem, knot=3)
    u = np.random.default_rng(2).normal(size=(2, bp.space.n_knots, 4))
    z = {**bp.space.initial(), B.SCHEDULE: jnp.asarray(u)}
    ff, ff_free = np.asarray(bp.space.feedforward(z)), np.asarray(free.space.feedforward(z))
    assert np.all(ff[:, :first] == 0.0)
    np.testing.assert_array_equal(ff[:, first:], ff_free[:, first:])


def test_a_causal_design_is_inside_its_preview_limited_bound(problem):
    """The bound's premise: a causal controller at rest on the levelled vehicle commands no
    force before the road's first feature reaches its front wheels, so its replay with the
    preview-0 mask is its ride (same objective and margins)."""
    params, ctrl = _design(problem)
    forces = np.asarray(B._commands(problem, params, ctrl))
    first = B.information_start(problem, 0.0)
    for s in range(2):
        assert np.max(np.abs(forces[s, :first[s]])) < 1e-9
    bp = B.bound_problem(problem, knot=1, start=(params, ctrl), preview=0.0)
    replay = D.final_check(bp, bp.space.initial())
    design = D.final_check(problem, problem.space.initial())
    assert replay["objective"] == pytest.approx(design["objective"], rel=1e-10)
    np.testing.assert_allclose(replay["margins"], design["margins"], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("preview", [-1.0, float("nan"), True, "2 m"])
def test_a_bad_preview_distance_is_refused(problem, preview):
    with pytest.raises(ValueError, match=r"preview = .* must be a distance \(m\) >= 0"):
        B.bound_problem(problem, preview=preview)
