"""The one evaluation pipeline: design values -> (vehicle, controller) -> rides -> metrics ->
constraint margins -> objective.

Every tool evaluates designs here: the optimizer (`ambujax.analysis.optimize`), Pareto fronts, sensitivity
reports, sweeps (one ride per point, `ride_outputs`) and the paper reproduction. So each
constraint, each margin and the objective are defined once, in this module.

**Objective.** The scenario-weighted mean of the patient's comfort relative to the non-isolated
ambulance on the same ride. By default (``objective="comfort"``) the composite
``(a_w/a_w⁰ + VDV/VDV⁰ + a_w,head/a_w,head⁰) / 3`` (`COMFORT`: Wk at the pelvis, Wj at the
head); ``objective="a_w"`` is the pelvis a_w ratio alone; a dict of weights, e.g. ``{"a_w": 2,
"vdv": 1}``, gives ``Σ w_k m_k/m_k⁰ / Σ w_k`` over the named metrics of `COMFORT`
(`objective_weights`). A design file chooses it with ``[optimize] objective``.

**Constraints** (`CONSTRAINTS`), each the largest value of a ride's signal as a fraction of its
limit, ``c = value / limit``: peak *commanded* motor force ≤ ``motor.peak_force`` (the applied
force saturates smoothly, so the command is what must stay inside the limit), |stroke| ≤
``motor.stroke_limit``, motor speed ≤ ``motor.max_speed``, and the r.m.s. motor force ≤
``motor.continuous_force`` (the thermal limit). The limits are the design's own parameters.

- The **margin** of a constraint is ``1 − c`` (a fraction of the limit; ≥ 0 where the limit
  holds). Sweeps report it for every ride; a failed ride's margin is NaN.
- The optimizer's constraint is ``g = c − 1 + m ≤ 0`` in every scenario (``g = m − margin``),
  with ``m`` the problem's required margin (`Problem.margin`, ``[optimize] margin``; 0 by
  default) and the r.m.s. force applied on random roads only (``g = −1`` elsewhere). A design
  is *feasible* when every true margin is at least ``m``. Peaks enter through a smooth
  maximum, the log-sum-exp ``τ log Σ exp(x_i/τ)`` of the normalized magnitudes with ``τ =
  SMOOTH_TAU``: it is never below the true maximum (so a smooth constraint that holds implies
  the true one) and exceeds it by at most ``τ log N``; the actual gap is reported.

**Problem.** `make_problem` builds a `Problem` — a design space, a scenario batch and the
simulation settings — and simulates the non-isolated reference once; `Problem.evaluate` maps an
unconstrained design vector to the objective, the constraints and every per-scenario metric in
one jitted, vmapped simulation; `final_check` re-simulates a design and reports its true
margins.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _checks as C
from .. import _xla
from .. import params as P
from .. import validation as _validation
from ..controllers import Passive
from ..simulation import (STATUS_OK, SensorNoise, ride_metrics, ride_status, simulate,
                          status_message)
from .scenarios import DEFAULT_SCENARIOS, Scenario, ScenarioBatch, scenario_batch
from .space import DesignSpace, design_space

SMOOTH_TAU = 0.002
"""Temperature of the smooth maximum of the normalized peaks (-)."""
COMFORT = ("a_w", "vdv", "a_w_head")
"""The comfort metrics whose ratios to the non-isolated ride make the objective."""
OBJECTIVES = {"comfort": {k: 1.0 for k in COMFORT}, "a_w": {"a_w": 1.0}}
"""The named objectives: metric -> weight (the composite comfort, and a_w alone)."""


def objective_weights(objective="comfort") -> tuple:
    """The objective's ``((metric, weight), ...)``: a name of `OBJECTIVES` or a dict of weights
    (≥ 0, at least one > 0) over the metrics of `COMFORT`. `ValueError` names the fix."""
    if isinstance(objective, str):
        if objective not in OBJECTIVES:
            raise ValueError(f"objective = {objective!r} is unknown; choose one of "
                             f"{', '.join(repr(k) for k in OBJECTIVES)}, or give weights of "
                             f"{', '.join(COMFORT)} (e.g. {{\"a_w\": 2.0, \"vdv\": 1.0}}).")
        objective = OBJECTIVES[objective]
    if not isinstance(objective, dict) or not objective:
        raise ValueError(f"objective = {objective!r} must be a name ({', '.join(OBJECTIVES)}) or "
                         f"a non-empty table of weights of {', '.join(COMFORT)}.")
    out = []
    for k, w in objective.items():
        if k not in COMFORT:
            raise ValueError(f"objective weight {k!r} is not a comfort metric; the metrics are "
                             f"{', '.join(COMFORT)}.")
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not w >= 0 \
                or w == float("inf"):
            raise ValueError(f"objective weight {k} = {w!r} must be a finite number >= 0.")
        out.append((k, float(w)))
    if not sum(w for _, w in out) > 0:
        raise ValueError(f"objective weights {dict(out)} sum to 0; give one a weight > 0.")
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class Constraint:
    """One hardware limit of every ride.

    - `name`: its name in the optimizer and the reports (``"peak_force"``).
    - `limit`: the `ambujax.Params` path of the limit (``"motor.peak_force"``).
    - `metric`: the `ambujax.ride_metrics` key the limit applies to (``"max_force_cmd"``).
    - `signal`: the `ambujax.Trajectory` field whose largest magnitude `metric` is, for the
      optimizer's smooth maximum; None for a metric that is not a peak (the r.m.s. force).
    - `margin`: the name of its margin among a sweep's outputs (``"margin_force"``).
    - `label`: a short description.
    - `random_only`: applied by the optimizer on random roads only.
    """

    name: str
    limit: str
    metric: str
    signal: str | None
    margin: str
    label: str
    random_only: bool = False


CONSTRAINTS = (
    Constraint("peak_force", "motor.peak_force", "max_force_cmd", "force_cmd", "margin_force",
               "peak motor force"),
    Constraint("stroke", "motor.stroke_limit", "max_stroke", "stroke", "margin_stroke",
               "AVI stroke"),
    Constraint("motor_speed", "motor.max_speed", "max_speed", "stroke_rate", "margin_speed",
               "motor speed"),
    Constraint("rms_force", "motor.continuous_force", "rms_force", None, "margin_rms_force",
               "r.m.s. motor force", random_only=True),
)
"""The hardware constraints, in the order of the optimizer's constraint columns."""
CONSTRAINT_NAMES = tuple(c.name for c in CONSTRAINTS)


def constraint(name: str) -> Constraint:
    """The `Constraint` called `name` (``"peak_force"``, ``"stroke"``, ...)."""
    for c in CONSTRAINTS:
        if c.name == name:
            return c
    raise ValueError(f"unknown constraint {name!r}; the constraints are "
                     f"{', '.join(CONSTRAINT_NAMES)}.")


def smooth_max(x, tau=SMOOTH_TAU):
    """``τ log Σ exp(x/τ)`` over all entries: ≥ max(x), and at most ``τ log N`` above it."""
    x = jnp.ravel(x)
    return tau * jax.nn.logsumexp(x / tau)


def ride_outputs(traj, params: P.Params) -> dict:
    """The scalar outputs of one ride on the vehicle `params`: every metric of `ride_metrics`,
    every constraint's margin ``1 − value / limit`` and ``status``, the ride's `ride_status`
    (the one definition every pipeline reads). Every metric and margin of a failed ride is
    NaN."""
    out = dict(ride_metrics(traj))
    for c in CONSTRAINTS:
        out[c.margin] = 1.0 - out[c.metric] / P.get_path(params, c.limit)
    out["status"] = ride_status(traj)
    return out


def ride_limits(outputs: dict, params: P.Params, random: bool) -> dict:
    """Every hardware limit of one ride, from its `ride_outputs` (concrete values): constraint
    name -> ``{"label", "value", "limit", "unit", "margin", "applies"}`` with the ride's value
    and the rating (both in the limit's SI unit), the margin ``1 − value / limit`` (a fraction,
    positive inside the limit; NaN for a failed ride) and whether the limit applies to the ride
    (the r.m.s. force only on a random road, as in the design problem)."""
    out = {}
    for c in CONSTRAINTS:
        out[c.name] = {"label": c.label, "value": float(outputs[c.metric]),
                       "limit": float(P.get_path(params, c.limit)),
                       "unit": P.field_info(c.limit)["unit"],
                       "margin": float(outputs[c.margin]),
                       "applies": bool(random or not c.random_only)}
    return out


class Problem(eqx.Module):
    """A design problem: the design space, the scenario batch and the simulation settings."""

    space: DesignSpace
    batch: ScenarioBatch
    reference: dict
    """Non-isolated ambulance metrics per scenario (`COMFORT`) for normalization."""
    duration: float = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    remat: bool = eqx.field(static=True, default=False)
    objective: tuple = eqx.field(static=True, default=tuple((k, 1.0) for k in COMFORT))
    """``((metric, weight), ...)`` of the objective (`objective_weights`)."""
    margin: jax.Array = eqx.field(default=0.0, converter=lambda x: jnp.asarray(x, float))
    """Required margin on every limit, a fraction of the limit (0: the limit itself); dynamic,
    so a new margin does not recompile the evaluation."""
    names: tuple = eqx.field(static=True, default=())
    """The rides' names, in batch order: the nominal scenarios', then the sampled cases' of an
    uncertainty set (`ambujax.design.uncertainty`)."""
    uncertainty: object = eqx.field(static=True, default=None)
    """The `UncertaintySet` the sampled cases were drawn from, or None (its `statistic`
    summarizes the rides into the objective; without one, their weighted mean)."""

    @property
    def n_steps(self) -> int:
        """Samples per ride."""
        return int(round(self.duration / self.dt))

    def select(self, indices) -> "Problem":
        """The same problem on the rides at `indices` alone (batch order, `names`): their
        scenarios, sampled cases and references, the same objective statistic, limits and
        margin — e.g. one ride's own best design (`studies/adaptation.py --oracle`)."""
        idx = [int(i) for i in indices]
        n = int(self.batch.speed.shape[0])
        bad = [i for i in idx if not 0 <= i < n]
        if not idx or bad:
            raise ValueError(f"select: ride indices {bad or idx} are not in 0 ... {n - 1} "
                             f"(this problem has {n} rides: {', '.join(self.names)}).")
        take = jnp.asarray(idx)
        return dataclasses.replace(
            self, batch=jax.tree_util.tree_map(lambda x: x[take], self.batch),
            reference={k: v[take] for k, v in self.reference.items()},
            names=tuple(self.names[i] for i in idx) if self.names else ())

    def rides(self, params: P.Params, controller, config="isolated", feedforward=None):
        """The trajectories (leading axis: scenario) of the vehicle `params` (nominal load; each
        scenario's load is added) under `controller`; `feedforward`: an (S, N, 4) force
        schedule per scenario added to the commands (N; `ambujax.simulate`), or None."""
        batch = self.batch

        def one(road, speed, m, dx, dy, ff, k, bias, schedule):
            p = P.with_payload(params, m, dx, dy)
            if k is not None:
                p = P.set_path(p, "air_spring.stiffness_factor", k)
            noise = None if bias is None else SensorNoise(bias=bias)
            return simulate(p, road, controller, config=config, speed=speed,
                            duration=self.duration, dt=self.dt, remat=self.remat,
                            feedforward=ff, load_change=schedule, noise=noise)

        if feedforward is not None and jnp.shape(feedforward) != (
                batch.speed.shape[0], self.n_steps, 4):
            raise ValueError(f"feedforward has shape {jnp.shape(feedforward)}; it must be "
                             f"({batch.speed.shape[0]}, {self.n_steps}, 4): one force (N) per "
                             "scenario, sample and motor.")
        args = (batch.road, batch.speed, batch.payload_mass, batch.payload_dx,
                batch.payload_dy, feedforward, batch.stiffness, batch.bias, batch.schedule)
        if batch.schedule is not None:
            # Rides with load changes run one after another: vmapped, their several stretches'
            # batched CPU LAPACK kernels (jaxlib 0.10) deadlock from 8 rides on (measured; 4
            # do not), and on the CPU a vmapped batch gains nothing per ride anyway.
            return jax.lax.map(lambda a: one(*a), args)
        return jax.vmap(one)(*args)

    def simulate_batch(self, z, config="isolated"):
        """The trajectories of design `z` in every scenario (``config="nonisolated"``: the
        ambulance without isolation, motors off)."""
        params = self.space.params(z)
        ctrl = self.space.controller(z) if config == "isolated" else Passive()
        return self.rides(params, ctrl, config)

    def summarize(self, comfort):
        """The objective from the per-ride comfort ratios (S,): their weighted mean, their
        largest value or their quantile (the uncertainty set's `statistic`)."""
        u = self.uncertainty
        if u is not None and u.statistic == "worst":
            return jnp.max(comfort)
        if u is not None and u.statistic == "quantile":
            return jnp.quantile(comfort, u.quantile)
        w = self.batch.weight
        return jnp.sum(w * comfort) / jnp.sum(w)

    def evaluate(self, z):
        """Objective, constraints (S, 4) and diagnostics of design `z`."""
        return self.evaluate_design(self.space.params(z), self.space.controller(z))

    def evaluate_design(self, params: P.Params, controller, feedforward=None):
        """Objective, constraints ``g`` (S, 4) and per-scenario diagnostics of the vehicle
        `params` under `controller` (see the module docstring), with an optional (S, N, 4)
        feedforward force schedule (`rides`)."""
        return self.assess(params, self.rides(params, controller, feedforward=feedforward))

    def assess(self, params: P.Params, trajs):
        """Objective, constraints ``g`` (S, 4) and per-scenario diagnostics of the rides
        `trajs` (leading axis: scenario, as `rides` gives them) of the vehicle `params`."""
        metrics = jax.vmap(ride_metrics)(trajs)
        ref = self.reference
        total = sum(wk for _, wk in self.objective)
        comfort = sum(wk * (metrics[k] / ref[k]) for k, wk in self.objective) / total
        objective = self.summarize(comfort)
        # Peaks (a signal) come first in `CONSTRAINTS` and non-peak limits apply on random roads
        # only (tests/design/test_evaluate.py holds the table to it), so the columns keep their
        # order.
        smooth, true, g = [], [], []
        for c in CONSTRAINTS:
            limit = P.get_path(params, c.limit)
            value = metrics[c.metric] / limit  # the true value c; the margin is 1 − c
            if c.signal is not None:
                smooth.append(jax.vmap(smooth_max)(jnp.abs(getattr(trajs, c.signal)) / limit))
                true.append(value)
            g.append(jnp.where(self.batch.random, value - 1.0, -1.0) if c.random_only
                     else None)
        smooth, true = jnp.stack(smooth, axis=1), jnp.stack(true, axis=1)
        rest = jnp.stack([x for x in g if x is not None], axis=1)
        g_smooth = jnp.concatenate([smooth - 1.0, rest], axis=1) + self.margin
        g_true = jnp.concatenate([true - 1.0, rest], axis=1)
        aux = {"comfort": comfort, "g_true": g_true, "g_design": g_true + self.margin,
               "smooth_gap": smooth - true,
               "status": jax.vmap(ride_status)(trajs),
               **{k: metrics[k] for k in ("a_w", "vdv", "a_w_head", "max_force",
                                          "max_force_cmd", "max_stroke", "max_speed",
                                          "rms_force")},
               "reduction_a_w_pct": 100.0 * (1.0 - metrics["a_w"] / ref["a_w"])}
        return objective, g_smooth, aux


def check_margin(name: str, value) -> float:
    """A required margin (a fraction of every limit, in [0, 0.5]) as a float; `ValueError`
    naming the field `name` otherwise."""
    return C.number(name, value, C.Range(0.0, 0.5), "-",
                    "It is the fraction of each limit a design must keep free (0.01: 1 %).")


@_xla.jit
def _reference_rides(problem: "Problem"):
    """The statuses and metrics of the non-isolated rides of `problem`'s scenarios; one
    compiled program per problem structure (a later problem of the same structure reuses
    it)."""
    trajs = problem.simulate_batch(problem.space.initial(), config="nonisolated")
    return jax.vmap(ride_status)(trajs), jax.vmap(ride_metrics)(trajs)


def make_problem(space: DesignSpace | None = None, scenarios=DEFAULT_SCENARIOS, *,
                 duration=8.0, dt=1e-3, remat=False, objective="comfort",
                 margin=0.0, uncertainty=None) -> Problem:
    """Build a `Problem`; the non-isolated reference metrics are simulated once here.
    `objective`: ``"comfort"`` (the composite), ``"a_w"`` or a dict of weights (module
    docstring); `margin`: the margin every limit must keep (a fraction of the limit, in
    [0, 0.5]; module docstring); `uncertainty`: an `ambujax.design.UncertaintySet` whose
    sampled cases ride beside the scenarios (each with its own non-isolated reference), the
    objective their `statistic`, the limits constraints in every one of them.

    Needs JAX's 64-bit mode (`ambujax.use_float64`): `ValueError` otherwise, before any
    compute."""
    if not jax.config.jax_enable_x64:
        raise ValueError("the design problem needs float64, and JAX's 64-bit mode is off: call "
                         "ambujax.use_float64() at the start of the program, before creating "
                         "any arrays (or set JAX_ENABLE_X64=1 before starting Python).")
    weights = objective_weights(objective)
    margin = check_margin("margin", margin)
    space = design_space() if space is None else space
    for i, sc in enumerate(scenarios):
        if not isinstance(sc, Scenario):
            raise TypeError(f"scenarios[{i}] must be an ambujax.design.Scenario, got "
                            f"{type(sc).__name__}.")
        _validation.check_speed(sc.speed_kmh / 3.6)
    duration, dt = _validation.check_time(duration, dt)
    # Every design the optimizer can reach is a physical vehicle, sampled finely enough.
    space.check(loads=sorted({sc.load for sc in scenarios}), dt=dt)
    names = tuple(sc.name for sc in scenarios)
    if uncertainty is not None:
        from .uncertainty import UncertaintySet, uncertain_batch
        if not isinstance(uncertainty, UncertaintySet):
            raise TypeError("uncertainty must be an ambujax.design.UncertaintySet, got "
                            f"{type(uncertainty).__name__}.")
        batch, names = uncertain_batch(uncertainty, scenarios, space.base, duration, dt)
    else:
        batch = scenario_batch(scenarios, space.base)
    if not float(jnp.sum(batch.weight)) > 0:
        raise ValueError("the scenario weights sum to 0; give at least one scenario a weight > 0.")
    tmp = Problem(space=space, batch=batch, reference={}, duration=float(duration), dt=float(dt),
                  remat=remat)  # (the reference rides depend on neither objective nor margin)
    ref_status, m = _reference_rides(tmp)
    reference = {k: m[k] for k in COMFORT}
    failed = [f"{name}: {status_message(code)}"
              for name, code in zip(names, np.asarray(ref_status)) if code != STATUS_OK]
    if failed:
        raise ValueError("the non-isolated reference ride failed in "
                         f"{'; '.join(failed)}; the objective is relative to it.")
    return Problem(space=space, batch=batch, reference=reference, duration=float(duration),
                   dt=float(dt), remat=remat, objective=weights, margin=margin, names=names,
                   uncertainty=uncertainty)


_FORWARD = _xla.jit(lambda problem, z: problem.evaluate(z))


@_xla.jit
def _forward_design(problem: Problem, params: P.Params, controller):
    trajs = problem.rides(params, controller)
    return (*problem.assess(params, trajs), trajs)


def final_check(problem: Problem, z) -> dict:
    """Re-simulate design `z` and report every true constraint's margin per scenario."""
    return _checked(problem, *_FORWARD(problem, z))


def check_design(problem: Problem, params: P.Params, controller) -> dict:
    """`final_check` of the vehicle `params` under `controller` (e.g. a design with its
    adaptation off, `DesignSpace.without_adaptation`): the objective, every true margin per
    scenario (``margins``: ``1 − value / limit``, a fraction; NaN for a failed ride), the
    per-scenario diagnostics and the rides themselves (``trajectories``: a `Trajectory` whose
    leading axis is the scenario). One compiled program per controller structure."""
    *out, trajs = _forward_design(problem, params, controller)
    return {**_checked(problem, *out), "trajectories": trajs}


def _checked(problem: Problem, obj, g, aux) -> dict:
    status = np.asarray(aux["status"])
    # A failed ride has no margins (its trajectory is not a result): NaN, with its status.
    g_true = np.where((status == STATUS_OK)[:, None], np.asarray(aux["g_true"]), np.nan)
    return {
        "objective": float(obj),
        "finite": bool(np.isfinite(float(obj)) and np.all(np.isfinite(g_true))
                       and np.all(status == 0)),
        "constraints_true": g_true,
        "margins": -g_true,
        "smooth_gap": np.asarray(aux["smooth_gap"]),
        "all_satisfied": bool(np.all(g_true <= 0) and np.all(status == 0)),
        "margin_required": float(problem.margin),
        "margin_met": bool(np.all(g_true + problem.margin <= 0) and np.all(status == 0)),
        "per_scenario": {k: np.asarray(v) for k, v in aux.items()},
    }
