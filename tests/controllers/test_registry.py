"""The controller registry: every registered controller through the simulator under `jit`,
`vmap` and `grad`, and a controller defined *here*, outside the package, registered with one
call and then designed, swept and analysed by the unchanged tools."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import ambujax as aj
from ambujax import controllers
from ambujax import design as D
from ambujax.analysis import optimize as O
from ambujax.report import optimize as report_optimize
from ambujax import params as P
from ambujax.analysis import sensitivity as SE
from ambujax.analysis import sweep as SW
from ambujax.controllers import ControllerSpec, Tunable

ROAD = aj.WattHump(start=0.1)
SPEED = 20 / 3.6
DURATION = 0.3


BUILT_IN = ("passive", "skyhook", "sof", "pole", "lqr", "mrac", "sof_mrac", "sof_preview",
            "sof_mrac_preview", "sof_mrac_scan")


def test_the_parametrization_below_is_every_registered_controller():
    assert set(controllers.names()) - {"relsky"} == set(BUILT_IN)


# The MRAC's case is slow-marked (about 25 s of compilation): by default its rides are checked
# under jit and vmap by controllers/test_mrac.py::test_vmap_over_gains_and_loads_equals_loop
# and its gradients against finite differences by
# analysis/test_optimize.py::test_gradients_of_objective_and_constraints_match_finite_differences;
# the augmented MRAC ("sof_mrac"), which shares its adaptive laws, runs here by default. The
# preview controllers are slow-marked too (suite time): their rides run under jit(vmap) in
# controllers/test_preview.py (test_registered_preview_controllers_build_vmap_and_start_as_
# their_base) and their gradients against central differences there
# (test_preview_gain_and_speed_gradients_match_central_differences), the scanner's in
# controllers/test_scanner.py.
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow)
                                  if n in ("mrac", "sof_preview", "sof_mrac_preview",
                                           "sof_mrac_scan") else n
                                  for n in controllers.names()])
def test_every_registered_controller_under_jit_vmap_grad(name):
    """Each controller of the registry (as registered when the tests are collected), built
    from its design space, rides under one `jit(vmap(value_and_grad))`; the gradient along a
    random direction of the design vector matches a central difference of the same compiled
    function (float64)."""
    assert name in controllers.names()
    space = D.design_space(controller=name)
    z0 = space.initial()
    flat, unravel = ravel_pytree(z0)

    def a_w(v):
        z = unravel(v)
        traj = aj.simulate(space.params(z), ROAD, space.controller(z), speed=SPEED,
                           duration=DURATION)
        return aj.ride_metrics(traj)["a_w"]

    fn = jax.jit(jax.vmap(jax.value_and_grad(a_w)))
    d = np.random.default_rng(0).standard_normal(flat.shape)
    d /= np.linalg.norm(d)
    h = 1e-4
    vals, grads = fn(jnp.stack([flat, flat + h * d, flat - h * d]))
    assert np.all(np.isfinite(vals)) and np.all(np.isfinite(grads))
    fd = (float(vals[1]) - float(vals[2])) / (2 * h)
    ad = float(grads[0] @ d)
    # A central difference with h = 1e-4 in z is accurate to O(h²) ~ 1e-8 relative in float64;
    # 1e-4 leaves room for the sampled ride's kinks (the hump's edges) near the direction.
    assert abs(ad - fd) <= 1e-4 * abs(fd) + 1e-9, (name, ad, fd)


def test_registry_refuses_bad_specs():
    with pytest.raises(ValueError, match="already registered"):
        controllers.register(ControllerSpec("skyhook", aj.Skyhook, lambda params, gain: None))
    with pytest.raises(ValueError, match="field of ambujax.Params"):
        controllers.register(ControllerSpec("motor", aj.Skyhook, lambda params: None))
    with pytest.raises(TypeError, match="subclass of ambujax.Controller"):
        ControllerSpec("thing", dict, lambda params: None)
    with pytest.raises(ValueError, match="default 0.0 must lie strictly inside"):
        Tunable("gain", 0.0, 1.0, 10.0, "log")
    with pytest.raises(ValueError, match="lower = .* is out of range"):
        Tunable("gain", 5.0, -1.0, 10.0, "linear", "N s/m", rule=aj._checks.NONNEGATIVE)
    with pytest.raises(ValueError, match=r"unknown controller 'pid'; the registered"):
        controllers.get("pid")
    with pytest.raises(ValueError, match="has no tunable 'gian'; its tunables: skyhook.gain"):
        controllers.get("skyhook").make(P.Params(), {"gian": 1.0})


# ----------------------------------------------------------------------------------------------
# A controller from outside the package


class _RelativeSky(aj.Controller):
    """A skyhook written from scratch: ``F = −c v_comp`` at each mount, with a second, relative
    damping term ``− c_rel (v_comp − v_body)``. With ``c_rel = 0`` it is `ambujax.Skyhook`."""

    c: jax.Array
    c_rel: jax.Array

    def init(self, dt):
        return ()

    def step(self, state, meas, dt):
        v = meas.comp_velocity
        return -self.c * v - self.c_rel * (v - meas.body_velocity), state


@pytest.fixture
def relsky():
    spec = controllers.register(ControllerSpec(
        name="relsky", cls=_RelativeSky,
        build=lambda params, c, c_rel: _RelativeSky(jnp.asarray(c), jnp.asarray(c_rel)),
        tunables=(Tunable("c", 3000.0, 100.0, 3e4, "log", "N s/m", "absolute damping",
                          aj._checks.NONNEGATIVE),
                  Tunable("c_rel", 0.0, -1.0, 1.0, "linear", "N s/m", "relative damping",
                          in_space=False)),
        summary="test-only skyhook"))
    yield spec
    controllers.unregister("relsky")
    assert "relsky" not in controllers.names()


@pytest.mark.slow  # by default the user controller goes through the design space in the sweep test
# here and a design file starts another controller's space in analysis/test_optimize.py
def test_user_controller_optimized_from_a_design_file(relsky, tmp_path):
    """``[optimize] controller = "relsky"`` and its tunable as a variable: the unchanged design
    tools build the space, evaluate it, take optimizer steps and write a design file that reads
    back to the same controller."""
    cfg_path = tmp_path / "design.toml"
    cfg_path.write_text('[optimize]\ncontroller = "relsky"\nduration = 0.3\nmax_iter = 1\n'
                        '[[scenario]]\nroad = "watt"\nspeed_kmh = 20.0\n'
                        '[variables."relsky.c"]\nlower = 200.0\nupper = 2e4\ninitial = 1500.0\n'
                        'scale = "log"\n')
    problem, settings, run = O.problem_from_config(O.load_config(cfg_path))
    assert problem.space.controller_name == "relsky"
    assert [v.name for v in problem.space.variables] == [
        "air_spring.volume", "air_spring.damping", "relsky.c"]
    assert problem.space.variables[2].unit == "N s/m"
    result = O.optimize(problem, max_iter=run["max_iter"], settings=settings)
    assert result.final["finite"]
    assert result.final["objective"] <= result.history[0]["objective"] + 1e-12
    report_optimize.write_results(problem, result, tmp_path / "out", ["watt@20/nominal"])
    controller, values = D.read_design(tmp_path / "out" / "design.toml")
    assert controller == "relsky" and set(values) == {v.name for v in problem.space.variables}
    # A tunable of another controller, or an unknown one, is refused naming the fix.
    cfg_path.write_text('[optimize]\ncontroller = "relsky"\n[variables."mrac.lam"]\n'
                        'lower = 1.0\nupper = 10.0\ninitial = 3.0\n')
    with pytest.raises(ValueError, match=r"is a tunable of the controller 'mrac', but the "
                                         r"controller here is 'relsky'"):
        O.problem_from_config(O.load_config(cfg_path))


@pytest.mark.slow  # one of the suite's heaviest (pytest -m slow runs it)
def test_user_controller_swept_like_a_builtin(relsky):
    """A sweep over the user controller's tunables — one in its design space, one not — gives
    the built-in skyhook's results where its law is the skyhook's (c_rel = 0)."""
    gains = [1000.0, 5000.0]
    case = dict(road="watt", duration=DURATION)
    ours = SW.sweep(SW.Case(controller="relsky", **case),
                    {"relsky.c": gains, "relsky.c_rel": [0.0, 800.0]}, progress=False)
    theirs = SW.sweep(SW.Case(controller="skyhook", **case), {"skyhook.gain": gains},
                      progress=False)
    same = ours.sel({"relsky.c_rel": 0.0})
    np.testing.assert_allclose(same["a_w"].values, theirs["a_w"].values, rtol=1e-12)
    np.testing.assert_allclose(same["margin_force"].values, theirs["margin_force"].values,
                               rtol=1e-12)
    other = ours.sel({"relsky.c_rel": 800.0})["a_w"].values
    assert np.all(np.abs(other - theirs["a_w"].values) > 1e-6 * theirs["a_w"].values)
    assert ours["relsky.c"].attrs == {"units": "N s/m", "long_name": "absolute damping"}
    with pytest.raises(ValueError, match=r"sweep axis 'skyhook.gain'.*controller here is 'relsky'"):
        SW.sweep(SW.Case(controller="relsky", **case), {"skyhook.gain": gains}, progress=False)


@pytest.mark.slow  # the sensitivity path is the default tests' (analysis/test_sensitivity.py); the user controller's
# tunables go through the same design space in the sweep and optimizer tests here
def test_user_controller_sensitivity(relsky):
    """The sensitivity report of a user controller's design: its tunable is a design value with
    its unit, and its elasticity of comfort agrees with a finite difference of the objective."""
    problem, z = SE.problem_for_design(None, (D.Scenario("watt", 20.0),), duration=DURATION,
                                       controller="relsky")
    sens = SE.sensitivity(problem, z, top=1, fd=False, curvature=None, progress=None)
    entry = next(e for e in sens.ranked("objective") if e["name"] == "relsky.c")
    assert entry["kind"] == "design" and entry["unit"] == "N s/m"
    fn = eqx.filter_jit(lambda zz: problem.evaluate(zz)[0])
    v = problem.space.variables[2]
    c0 = 3000.0
    h = 1e-3
    up, down = ({**z, v.name: v.to_unconstrained(c0 * (1 + s * h))} for s in (1, -1))
    fd = (float(fn(up)) - float(fn(down))) / (2 * h) / float(fn(z))
    assert entry["elasticity"] == pytest.approx(fd, rel=1e-3)
