"""The design optimizer: gradients, a known constrained optimum, resume, feasibility, rejection."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ambujax as aj
from analytic_problem import analytic as _analytic
from ambujax import design as D
from ambujax.analysis import optimize as O
from ambujax.design import evaluate
from ambujax.design import Variable, design_space, default_variables



@pytest.mark.parametrize("method, max_iter, inner", [("adam", 600, 20), ("lbfgs", 150, 10)])
def test_reaches_a_known_constrained_optimum(method, max_iter, inner):
    settings = O.ALSettings(method=method, learning_rate=0.05, lr_decay=0.995, inner=inner,
                            penalty0=10.0)
    res = O.optimize(_analytic(), max_iter=max_iter, settings=settings)
    x = np.asarray(res.state.z["x"])
    np.testing.assert_allclose(x, [1.0, 0.0], atol=2e-3)
    assert float(res.state.multipliers[0]) == pytest.approx(2.0, rel=2e-2)
    assert float(res.state.multipliers[1]) == 0.0
    assert res.final["constraints_true"][0, 0] <= 2e-3  # feasible within the tolerance


@pytest.mark.parametrize("method", ["adam", "lbfgs"])
def test_resume_gives_bitwise_the_same_result(tmp_path, method):
    settings = O.ALSettings(method=method, learning_rate=0.05, inner=5)
    straight = O.optimize(_analytic(), max_iter=40, settings=settings, out=tmp_path / "a",
                          checkpoint_every=7)
    O.optimize(_analytic(), max_iter=23, settings=settings, out=tmp_path / "b",
               checkpoint_every=7)  # "interrupted" after 23 iterations (last checkpoint: 21)
    resumed = O.optimize(_analytic(), max_iter=40, settings=settings, out=tmp_path / "b",
                         checkpoint_every=7, resume=True)
    for a, b in zip(jax.tree_util.tree_leaves(straight.state),
                    jax.tree_util.tree_leaves(resumed.state)):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    from ambujax.io.recorder import RunLog

    path = tmp_path / "b" / "log.jsonl"
    raw = [json.loads(line) for line in path.read_text().splitlines()]
    assert [r["iteration"] for r in raw if "iteration" in r] == list(range(40))
    assert [r["start_iteration"] for r in raw if "run_segment" in r] == [0, 23]
    assert [r["iteration"] for r in RunLog.history(path)] == list(range(40))
    assert [r["iteration"] for r in resumed.history] == list(range(40))  # the whole run's


def test_convergence_test_stops_a_run_and_a_resumed_run_stops_where_it_would_have(tmp_path):
    """With `patience`, a run ends once the best feasible objective has stopped improving (by
    `rel_tol`), near the known optimum and well before `max_iter`; the stop is decided from the
    records alone, so a run interrupted and resumed stops at the same iteration, bit for bit."""
    settings = O.ALSettings(learning_rate=0.05, lr_decay=0.995, inner=20, patience=40,
                            rel_tol=1e-6)
    res = O.optimize(_analytic(), max_iter=5000, settings=settings)
    n = int(res.state.iteration)
    assert res.final["stop"] == "converged" and 100 < n < 5000
    np.testing.assert_allclose(np.asarray(res.state.z["x"]), [1.0, 0.0], atol=5e-3)
    feasible = [r for r in res.history if r.get("accepted") and r["feasible"]]
    # Nothing in the last `patience` iterations improved the best by more than rel_tol.
    ref = min(r["objective"] for r in feasible if r["iteration"] <= n - 40)
    assert all(r["objective"] >= ref * (1 - 1e-6) for r in feasible if r["iteration"] > n - 40)
    without = O.optimize(_analytic(), max_iter=n + 50, settings=O.ALSettings(
        learning_rate=0.05, lr_decay=0.995, inner=20))
    assert without.final["stop"] == "max_iter" and int(without.state.iteration) == n + 50
    O.optimize(_analytic(), max_iter=n // 2, settings=settings, out=tmp_path / "r",
               checkpoint_every=9)  # "interrupted" halfway
    resumed = O.optimize(_analytic(), max_iter=5000, settings=settings, out=tmp_path / "r",
                         checkpoint_every=9, resume=True)
    assert resumed.final["stop"] == "converged" and int(resumed.state.iteration) == n
    for a, b in zip(jax.tree_util.tree_leaves(res.state),
                    jax.tree_util.tree_leaves(resumed.state)):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match=r"ALSettings.patience = 0 is out of range"):
        O.ALSettings(patience=0)


def test_resume_refuses_a_different_configuration(tmp_path):
    O.optimize(_analytic(), max_iter=10, settings=O.ALSettings(inner=5), out=tmp_path,
               checkpoint_every=5)
    mine = O.run_fingerprint(O.ALSettings(inner=5))[:12]
    other = O.run_fingerprint(O.ALSettings(inner=7))[:12]
    with pytest.raises(ValueError, match=f"another configuration.*{mine}.*{other}.*--overwrite"):
        O.optimize(_analytic(), max_iter=20, settings=O.ALSettings(inner=7), out=tmp_path,
                   checkpoint_every=5, resume=True)
    # Without the manifest (a folder from before run manifests), the checkpoint's own
    # fingerprint refuses, naming both short forms.
    (tmp_path / "run.json").unlink()
    with pytest.raises(ValueError, match=f"config_hash is {mine}, this run's is {other}"):
        O.optimize(_analytic(), max_iter=20, settings=O.ALSettings(inner=7), out=tmp_path,
                   checkpoint_every=5, resume=True)


@pytest.mark.parametrize("method", ["adam", "lbfgs"])
def test_unstable_trial_step_is_rejected_without_nans(method):
    # A large step lands beyond x0 = 0.3, where the "simulation" fails.
    settings = O.ALSettings(method=method, learning_rate=0.5, inner=5)
    res = O.optimize(_analytic(nan_beyond=0.3), max_iter=30, settings=settings)
    rejected = [r for r in res.history if not r["accepted"]]
    if method == "adam":
        assert rejected, "the test must provoke a rejection"
    # (L-BFGS's line search already refuses a non-finite trial point, so it seldom needs the
    # outer rejection; either way the iterates must stop at the failure boundary x0 = 0.3,
    # short of the unconstrained optimum x0 = 1 they are drawn to.)
    assert int(res.state.rejected) == len(rejected)
    assert float(res.state.z["x"][0]) > 0.2
    for leaf in jax.tree_util.tree_leaves(res.state):  # (optax's fresh L-BFGS state holds
        assert not np.any(np.isnan(np.asarray(leaf, dtype=float)))  # value = +inf by design)
    for leaf in jax.tree_util.tree_leaves((res.state.z, res.state.multipliers)):
        assert np.all(np.isfinite(np.asarray(leaf)))
    accepted = [r for r in res.history if r["accepted"]]
    assert all(np.isfinite(r["objective"]) for r in accepted)
    assert float(res.state.z["x"][0]) <= 0.3


def test_design_variables_stay_in_bounds_and_invert():
    space = design_space()
    z = space.initial()
    for v in space.variables:
        np.testing.assert_allclose(v.to_value(z[v.name]), np.asarray(v.initial), rtol=1e-12,
                                   atol=1e-12)
        big = {k: jnp.full_like(val, 60.0) for k, val in z.items()}
        small = {k: jnp.full_like(val, -60.0) for k, val in z.items()}
        assert np.all(np.asarray(space.values(big)[v.name]) <= np.asarray(v.upper) * (1 + 1e-12))
        assert np.all(np.asarray(space.values(small)[v.name]) >= np.asarray(v.lower) - 1e-12)


def test_bad_design_variables_and_config(tmp_path):
    with pytest.raises(ValueError, match="unknown design variable 'air_spring.colour'"):
        design_space((Variable("air_spring.colour", 0.0, 1.0, 0.5),))
    with pytest.raises(ValueError, match="must lie strictly inside its bounds"):
        Variable("air_spring.volume", 0.002, 0.03, 0.05, "log")
    with pytest.raises(ValueError, match="the controller 'mrac' has no tunable 'kp'; its "
                                         "tunables: mrac.lam"):
        design_space((Variable("mrac.kp", 0.0, 1.0, 0.5),))
    bad = tmp_path / "bad.toml"
    bad.write_text("[optimize]\nmax_iters = 3\n")
    with pytest.raises(ValueError, match=r"unknown key\(s\) max_iters in \[optimize\]"):
        O.load_config(bad)
    bad.write_text('[[scenario]]\nroad = "step"\nspeed_kmh = 20\ncolour = "red"\n')
    with pytest.raises(ValueError, match="unknown key.*colour"):
        O.load_config(bad)
    with pytest.raises(ValueError, match="unknown scenario road 'gravel'"):
        D.scenario_batch((D.Scenario("gravel", 20.0),))


def test_smooth_max_bounds_the_true_max():
    x = jnp.array([0.2, 0.9, 0.899, -3.0])
    sm = float(D.smooth_max(x))
    assert 0.9 <= sm <= 0.9 + D.SMOOTH_TAU * np.log(x.size)


@pytest.fixture(scope="module")
def small_problem():
    # Two scenarios (step, nominal and Table 5) over 2 s: small, but the full machinery.
    scenarios = (D.Scenario("step", 20.0, "nominal"), D.Scenario("step", 20.0, "table5"))
    return D.make_problem(scenarios=scenarios, duration=2.0)


def test_gradients_of_objective_and_constraints_match_finite_differences(small_problem):
    """The optimizer's reverse-mode gradient of the augmented Lagrangian, with a random positive
    multiplier on every constraint (so that every constraint's gradient enters it, each with its
    own weight), along a random direction in each design variable, against central differences
    of the same Lagrangian in float64. Both are the programs the optimizer runs (its step and the
    final check's forward; the next test reuses them)."""
    prob = small_problem
    settings = O.ALSettings(learning_rate=0.05, inner=4)
    state = O._init_state(prob, settings)
    rng = np.random.default_rng(0)
    lam = jnp.asarray(rng.uniform(15.0, 20.0, size=state.multipliers.shape))
    state = state._replace(multipliers=lam)
    _, _, g0, _, grad, finite = O._evaluate_step(prob, state)
    assert bool(finite)
    # Every constraint is active in the Lagrangian (λ + μ g > 0): each one's gradient counts.
    assert bool(jnp.all(lam + state.penalty * g0 > 0))
    z0 = state.z

    def lagrangian(z):
        obj, g, _ = evaluate._FORWARD(prob, z)
        return float(obj + O._lagrangian(g, lam, state.penalty))

    for name in z0:
        d = jnp.asarray(rng.normal(size=np.shape(z0[name])))
        ad = float(jnp.vdot(grad[name], d))

        def central(h):
            zp, zm = dict(z0), dict(z0)
            zp[name] = z0[name] + h * d
            zm[name] = z0[name] - h * d
            return (lagrangian(zp) - lagrangian(zm)) / (2 * h)

        # Richardson-extrapolated central differences at h = 4e-4 (error O(h⁴)): the outputs
        # carry round-off noise of about 1e-13 (iterative solves, the smooth maximum), which at
        # a plain h = 1e-5 already moves the smallest derivatives by several per cent, while a
        # plain larger h leaves an O(h²) error on the most curved ones (k_ff).
        h = 4e-4
        fd = (4 * central(h / 2) - central(h)) / 3
        assert abs(fd) > 0, name
        assert ad == pytest.approx(fd, rel=1e-4), name


def test_optimized_design_meets_every_true_constraint(small_problem):
    prob = small_problem
    res = O.optimize(prob, max_iter=12, settings=O.ALSettings(learning_rate=0.05, inner=4))
    assert res.final["all_satisfied"]
    # Independent re-simulation, scenario by scenario, of the optimized design.
    params = prob.space.params(res.state.z)
    ctrl = prob.space.controller(res.state.z)
    for load in ("nominal", "table5"):
        p = aj.load_case(load, params)
        tr = aj.simulate(p, aj.Step(height=0.05, start=1.0), ctrl, speed=20 / 3.6,
                         duration=2.0)
        assert int(tr.status) == 0
        assert float(jnp.max(jnp.abs(tr.force_cmd))) <= 1488.0  # the command, not just the output
        assert float(jnp.max(jnp.abs(tr.stroke))) <= 0.075
        assert float(jnp.max(jnp.abs(tr.stroke_rate))) <= 3.5
    # And the initial (paper) design violated the stroke limit on this problem.
    before = D.final_check(prob, prob.space.initial())
    assert not before["all_satisfied"]


def test_preview_bank_and_inner_method_from_config(tmp_path):
    """`preview_lags` adds the bank's feedforward columns and pole to the design space, and the
    controller of a design gets the bank; a bad value or method fails before any compute."""
    from ambujax.design import design_space as make_space, design_toml, read_design

    variables = default_variables(preview_lags=2)
    names = {v.name: v for v in variables}
    assert names["mrac.k_ff"].shape == (3, 10) and "mrac.preview_pole" in names
    space = make_space(variables)
    ctrl = space.controller(space.initial())
    assert ctrl.n_preview == 2 and ctrl.k_ff.shape == (3, 10)
    # A design written by the optimizer reads back to the same unconstrained vector.
    (tmp_path / "design.toml").write_text(design_toml(space.describe(space.initial())))
    controller, values = read_design(tmp_path / "design.toml")
    assert controller == "mrac"  # a file without a controller key is an MRAC design
    z = space.from_values(values)
    for k, v in space.initial().items():
        np.testing.assert_allclose(np.asarray(z[k]), np.asarray(v), atol=1e-12)
    with pytest.raises(ValueError, match="unknown variables"):
        space.from_values({"mrac.kp": 1.0})
    cfg = tmp_path / "c.toml"
    cfg.write_text("[optimize]\npreview_lags = -1\n")
    with pytest.raises(ValueError, match="preview_lags"):
        O.problem_from_config(O.load_config(cfg))
    cfg.write_text('[optimize]\nmethod = "newton"\n')
    with pytest.raises(ValueError, match="method = 'newton' is not one of 'adam', 'lbfgs'"):
        O.problem_from_config(O.load_config(cfg))


def test_limit_front_meets_each_limit_without_recompiling(small_problem):
    """A Pareto point is an optimized design that meets the swept limit at its value; changing
    the limit changes numbers only, so the simulator is not traced again."""
    from ambujax import simulation
    from ambujax.analysis import pareto

    settings = O.ALSettings(learning_rate=0.05, inner=4)
    loose = pareto.limit_front(small_problem, "stroke", [0.075], max_iter=12, settings=settings)
    traces = simulation.traces()
    tight = pareto.limit_front(small_problem, "stroke", [0.05], max_iter=12, settings=settings)
    assert simulation.traces() == traces
    for p in loose + tight:
        assert p["feasible"]
        assert p["max_stroke"] <= p["limit"]
    assert tight[0]["max_stroke"] <= 0.05 < 0.075
    with pytest.raises(ValueError, match="unknown limit 'speed'"):
        pareto.limit_front(small_problem, "speed", [1.0])
    with pytest.raises(ValueError, match="positive"):
        pareto.limit_front(small_problem, "stroke", [-0.05])


def test_warmup_ramps_the_first_steps():
    """Adam's first steps move each coordinate by about the learning rate (its normalized
    moment is ±1 while the gradient keeps its sign); a warm-up of W iterations scales step k by
    (k + 1) / W. On the analytic problem from (0, 0), the constraints inactive, both
    coordinates rise."""
    def moved(warmup, n):  # the design after n steps: the best one, evaluated at iteration n
        s = O.ALSettings(learning_rate=0.05, lr_decay=1.0, inner=100, warmup=warmup)
        return np.asarray(O.optimize(_analytic(), max_iter=n + 1, settings=s).state.z["x"])

    np.testing.assert_allclose(moved(0, 1), [0.05, 0.05], rtol=1e-6)
    np.testing.assert_allclose(moved(10, 1), [0.005, 0.005], rtol=1e-6)
    np.testing.assert_allclose(moved(10, 3), [0.03, 0.03], rtol=1e-3)  # 0.005 + 0.01 + 0.015
    assert O.settings_from_config({"optimize": {"warmup": 20}}).warmup == 20
    with pytest.raises(ValueError, match=r"\[optimize\] warmup = -1 is out of range"):
        O.settings_from_config({"optimize": {"warmup": -1}})


def test_step_scale_multiplies_a_variables_adam_steps():
    """`step_scale` makes a variable's Adam steps that many times the learning rate (the first
    step moves each coordinate by the learning rate, see the warm-up test); names that are not
    design variables, L-BFGS and bad factors are refused, naming them."""
    s = O.ALSettings(learning_rate=0.05, lr_decay=1.0, inner=100, step_scale=(("x", 3.0),))
    x = np.asarray(O.optimize(_analytic(), max_iter=2, settings=s).state.z["x"])
    np.testing.assert_allclose(x, [0.15, 0.15], rtol=1e-6)
    s = O.settings_from_config({"optimize": {"step_scale": {"b": 2.0, "a": 5}}})
    assert s.step_scale == (("a", 5.0), ("b", 2.0))
    with pytest.raises(ValueError, match="step_scale names 'y', which is not a design variable"):
        O.optimize(_analytic(), max_iter=1,
                   settings=O.ALSettings(step_scale=(("y", 2.0),)))
    with pytest.raises(ValueError, match="method = 'lbfgs'"):
        O.optimize(_analytic(), max_iter=1,
                   settings=O.ALSettings(method="lbfgs", step_scale=(("x", 2.0),)))
    with pytest.raises(ValueError, match=r"step_scale 'x' = 0\.0 is out of range"):
        O.settings_from_config({"optimize": {"step_scale": {"x": 0.0}}})
    with pytest.raises(ValueError, match="must be a table"):
        O.settings_from_config({"optimize": {"step_scale": 3.0}})


def test_convergence_test_settings_from_a_design_file():
    s = O.settings_from_config({"optimize": {"patience": 30, "rel_tol": 1e-4}})
    assert (s.patience, s.rel_tol) == (30, 1e-4)
    assert O.settings_from_config({"optimize": {}}).patience is None
    with pytest.raises(ValueError, match=r"\[optimize\] patience = 0 is out of range"):
        O.settings_from_config({"optimize": {"patience": 0}})
    with pytest.raises(ValueError, match=r"\[optimize\] rel_tol = 2\.0 is out of range"):
        O.settings_from_config({"optimize": {"rel_tol": 2.0}})


def test_starts_are_screened_and_the_best_is_kept(tmp_path):
    """The feasible start with the lowest objective is chosen over a better but infeasible one
    and over a failed one; with none feasible, the least infeasible; with none finite, a clear
    error. The run starts there, writes the screening, and resumes bit for bit."""
    prob = _analytic(nan_beyond=0.85)
    starts = [{"x": jnp.array(x)} for x in ([0.0, 0.0], [0.5, 0.4], [0.8, 0.8], [0.9, 0.0])]
    best, rows = O.screen_starts(prob, starts)
    assert best == 1
    assert [r["feasible"] for r in rows] == [True, True, False, False]
    assert rows[3]["finite"] is False and rows[2]["objective"] == pytest.approx(1.48)
    assert [r["chosen"] for r in rows] == [False, True, False, False]
    best, _ = O.screen_starts(_analytic(), [{"x": jnp.array([2.0, 1.0])},
                                            {"x": jnp.array([1.5, 0.5])}])
    assert best == 1  # max g = 1 against 2
    with pytest.raises(FloatingPointError, match="none of the 2 starting designs"):
        O.screen_starts(prob, [starts[3], starts[3]])

    settings = O.ALSettings(learning_rate=0.05, inner=5)
    res = O.optimize(prob, max_iter=20, settings=settings, out=tmp_path / "a", starts=starts,
                     start_names=["a", "b", "c", "d"], checkpoint_every=5)
    np.testing.assert_array_equal(res.history[0]["design"]["x"]["value"], [0.5, 0.4])
    assert [r["name"] for r in res.final["starts"] if r["chosen"]] == ["b"]
    assert json.loads((tmp_path / "a" / "starts.json").read_text())[1]["chosen"] is True
    O.optimize(prob, max_iter=12, settings=settings, out=tmp_path / "b", starts=starts,
               checkpoint_every=5)
    resumed = O.optimize(prob, max_iter=20, settings=settings, out=tmp_path / "b",
                         checkpoint_every=5, resume=True)
    np.testing.assert_array_equal(np.asarray(resumed.state.z["x"]), np.asarray(res.state.z["x"]))
    assert resumed.final["starts"][1]["chosen"] is True


def test_a_design_file_starts_another_controllers_design_space(tmp_path, monkeypatch):
    """An output-feedback design starts the augmented controller's space: the baseline gain,
    the air spring and the damper come from the file, the rest keeps its initial values; a
    value outside the new bounds is refused naming the file and the variable."""
    sof = design_space(controller="sof")
    z = sof.initial()
    z["sof.gain"] = z["sof.gain"] + 0.1
    path = tmp_path / "design.toml"
    path.write_text(D.design_toml(sof.describe(z), controller="sof"))
    aug = design_space(controller="sof_mrac")
    values, ignored = D.start_values(path, aug)
    assert ignored == []
    np.testing.assert_allclose(values["sof_mrac.gain"], sof.values(z)["sof.gain"])
    assert set(values) == {"sof_mrac.gain"} | {v.name for v in sof.variables} - {"sof.gain"}
    cfg = tmp_path / "opt.toml"
    cfg.write_text('[optimize]\ncontroller = "sof_mrac"\nstart = "design.toml"\n')
    loaded = O.load_config(cfg)
    assert loaded["optimize"]["start"] == [str(path.resolve())]
    starts = O.start_designs(aug, loaded["optimize"]["start"])
    assert [n for n, _ in starts] == ["initial design", str(path.resolve())]
    monkeypatch.chdir(tmp_path)  # inside the working folder, the tables show it relative
    assert O.start_designs(aug, [str(path.resolve())])[1][0] == "design.toml"
    np.testing.assert_allclose(aug.values(starts[1][1])["sof_mrac.gain"],
                               sof.values(z)["sof.gain"])
    mrac = design_space(controller="mrac")
    path_m = tmp_path / "mrac.toml"
    path_m.write_text(D.design_toml(mrac.describe(mrac.initial()), controller="mrac"))
    _, ignored = D.start_values(path_m, sof)
    assert "mrac.lam" in ignored
    narrow = design_space((Variable("air_spring.volume", 0.02, 0.03, 0.025, "log"),),
                          controller="sof")
    with pytest.raises(ValueError, match=r"start .*design\.toml.*air_spring\.volume"):
        O.start_designs(narrow, [path])
    cfg.write_text('[optimize]\nstart = "missing.toml"\n')
    with pytest.raises(ValueError, match=r"start 'missing\.toml': no such file"):
        O.load_config(cfg)
