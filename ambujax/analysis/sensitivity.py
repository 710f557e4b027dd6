"""Sensitivity of comfort and of the motor limits to every physical parameter and design variable.

At a design ``z`` of a `ambujax.analysis.optimize.Problem`, `sensitivity` returns the derivative
of every metric with respect to

* every **physical parameter**: every float leaf of `ambujax.Params`, named by its path
  (``body.mass``, ``suspension.k_front``, ``air_spring.volume``, ...), in its SI unit;
* every **design variable**, in physical units: the derivative is taken with respect to the
  variable's *value* (``mrac.lam[0]`` in rad/s, ``air_spring.volume`` in m³), not the
  optimizer's unconstrained ``z``. An array variable gets one entry per element, named with its
  index (``mrac.lam[0]``, ``mrac.k_ff[1,3]``; axes are ordered heave, pitch, roll; the k_ff
  columns are the body's velocity (1/s) and acceleration (-) at the AVI rectangle centre, then
  the front-to-rear preview lags (1/s), see `ambujax.controllers.MRAC`). A physical parameter
  that is also a design variable (``air_spring.volume``, ``air_spring.damping``) appears once,
  as the design variable.

**Metrics** (as the optimizer sees them, `Problem.evaluate`):

* ``objective``: the scenario-weighted comfort relative to the non-isolated ambulance (-);
* ``a_w[scenario]`` (m/s²) and ``vdv[scenario]`` (m/s^1.75) of the patient in every scenario;
* ``peak_force``, ``stroke``, ``motor_speed``, ``rms_force``: the worst case over the scenarios of
  each *smooth* constraint value ``c = value / limit`` — the smooth maximum of the normalized
  peak (or the r.m.s. force) as a fraction of its limit (`ambujax.design.evaluate`; the
  optimizer's ``g = c − 1`` at zero required margin). The derivative is that of the worst
  (active) scenario, which the report names. Its closeness to the limit is reported as the
  project's **margin** ``1 − c`` (`Metric.margin`, a fraction; positive inside the limit), as
  everywhere else (`ambujax.design.ride_limits`).

**Elasticities.** ``E = (p / J) ∂J/∂p``: a 1 % larger ``p`` changes ``J`` by ``E`` %. For a
constraint ``J = c`` (never near zero, unlike the margin ``1 − c``), so ``E`` is the
elasticity of the smooth peak itself with respect to every parameter other than the limit; the
limit's own elasticity is about −1. Entries are ranked by ``|E|``. A parameter that is exactly
zero (e.g. the feedforward gains ``mrac.k_ff`` of the paper's design, the CG offsets) has zero
elasticity by definition: it is left out of the ranking and reported with its raw derivative
``∂J/∂p`` (unit of J per unit of p) in a table of its own. A metric that is exactly zero
(``rms_force`` without a random road: inactive, ``g = −1``) has no elasticity either.

**Skipped.** The payload leaves ``compartment.payload_mass``, ``payload_dx``, ``payload_dy`` are
set per scenario by its load case (`Scenario.load`), so the simulation never reads them; change
the scenarios instead. `Params` has no integer-like or derived float leaves (the body-alone CG,
the air-spring rates and the combined inertias are computed from the leaves, not stored), so
nothing else is skipped.

**Smoothness.** Where the ride is only piecewise smooth in a parameter, reverse mode returns the
derivative of the current piece. The wheelbase sets the rear axle's delay: on the ideal step the
rear wheel's input jumps at a sample that the wheelbase moves, so the wheelbase's derivatives of
the step's comfort metrics agree with finite differences only to about 10 %; the report flags
every parameter whose check disagrees beyond the tolerance of `fd_agreement`.

**What a change of a physical parameter means.** "What if the hardware were different": the
MRAC is designed on the nominal parameters (`DesignSpace.controller` designs it on
`DesignSpace.params`), so a physical parameter changes both the plant and the controller's design
model. The non-isolated reference that normalizes the objective is held fixed (the optimizer's
constant), so the objective's elasticity is that of the isolated ride's comfort metrics. The
Table 5 payload (78 kg at a fixed position) does not follow the parameters either, and the motor
limits normalize the constraints, so ``motor.peak_force`` and ``motor.stroke_limit`` have
elasticity ≈ −1 on their own constraint.

**Method.** One compiled function: reverse mode (`jax.jacrev`) of the seven per-scenario
quantities (comfort, a_w, VDV and the four ``c``) with respect to the flat vector of all
physical parameters and design values, vmapped over the scenarios, so a scenario's backward pass
only runs through its own simulation; the metrics are assembled from those rows (the objective is
their weighted mean). The top entries are cross-checked by central finite differences (relative
step ``fd_step``, `Settings`, with one Richardson extrapolation from ``h`` and ``h/2``), judged
by `fd_agreement` (a relative tolerance plus the differences' rounding-noise floor); the
same points give the second derivative (``curvature="fd"``), or it is computed exactly as a
Hessian-vector product, the gradient of ``∇J · t`` (``curvature="hvp"``, one more compilation).
The normalized curvature ``κ = (p² / J) ∂²J/∂p²`` gives
``J(p (1 + ε)) ≈ J (1 + E ε + κ ε² / 2)``; the linear model holds to within itself for
``|ε| < |2E/κ|`` (the "linear range").

**Settings.** `SETTINGS` (a `Settings`) is the one definition of how a report is computed —
ride duration and sample interval, scenarios, table rows, which entries are checked by finite
differences and with what step: ``ambujax sensitivity`` takes its defaults from it and
`studies/sensitivity_report.py` uses it, so both give the same numbers; every report records
the settings it used (`Sensitivity.settings`).

**Reports.** `ambujax.report.sensitivity.write_report` writes Markdown, a self-contained HTML
page (figures as base64 PNG, inline CSS), JSON (every entry) and the tornado figures, all
atomically.
"""

from __future__ import annotations

import dataclasses
import json
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from .. import _xla
from .. import design as D
from .. import params as P
from ..design import Problem, design_space, read_design, resolve
from ..design.scenarios import _road_numbers
from ..simulation import METRICS, STATUS_OK, status_message

PER_SCENARIO = ("comfort", "a_w", "vdv") + D.CONSTRAINT_NAMES
"""The seven quantities differentiated per scenario: comfort relative to the non-isolated
ambulance (-), a_w (m/s²), VDV (m/s^1.75) and the four smooth constraint values
``c = value / limit`` (-)."""
SKIPPED = {n: P.field_info(n)["set_by"] for n in P.leaf_names() if P.field_info(n)["set_by"]}
"""Float leaves of `Params` without a sensitivity, and why (their ``set_by`` metadata: the
payload is set per scenario by its load case)."""
ZERO_STEP_SCALE = {n: P.field_info(n)["magnitude"] for n in P.leaf_names()
                   if P.field_info(n)["magnitude"] is not None}
"""Reference magnitude of parameters that are zero by default, for the finite-difference step
(their ``magnitude`` metadata, in their unit; 1 where none is declared; a design variable uses
the larger magnitude of its bounds): the anti-roll bar's 20 kN/m."""
METRIC_UNITS = {"objective": "-", "a_w": METRICS["a_w"][0], "vdv": METRICS["vdv"][0],
                **{c: "-" for c in D.CONSTRAINT_NAMES}}
MARGIN_UNIT = "fraction of the limit (1 − value/limit; positive inside the limit)"
"""The unit of `Metric.margin` and of the ``margin`` entries of the JSON report."""
_METRIC_TITLES = {"objective": "comfort (objective)", "peak_force": "peak motor force",
                  "stroke": "AVI stroke", "motor_speed": "motor speed",
                  "rms_force": "r.m.s. motor force"}


# ----------------------------------------------------------------------------------------------
# Settings and the finite-difference tolerance, defined once

CURVATURE_METHODS = (None, "fd", "hvp")
"""The values of `Settings.curvature` (and of `sensitivity`'s `curvature`)."""
FD_RTOL = 1e-3
"""Relative tolerance of the finite-difference check (-): a derivative whose difference quotient
disagrees by more than this (beyond the noise floor, `fd_agreement`) is flagged as a mismatch;
the report treats its derivatives as approximate (a ride only piecewise smooth in it)."""
FD_NOISE = 1e-12
"""Relative rounding noise of one evaluation of a metric (-), for the finite-difference noise
floor (`fd_agreement`). On the smooth parameters of the default report the differences agree
with reverse mode to 1e-16 to 1e-15 of the metric per step; 1e-12 leaves three decades for the
rounding of longer rides and stays far below the piecewise-smooth disagreements (≥ 1e-8)."""
FD_AGREE, FD_MISMATCH, FD_BELOW_NOISE = "agrees", "mismatch", "both ≈ 0 (below the FD noise)"
"""The verdicts of `fd_agreement`."""


def _check_fd_options(top, fd_metrics, fd_step, curvature, fd=True, top_name="top"):
    """`ValueError` naming the field, its value and the fix for a bad finite-difference or
    curvature option (shared by `Settings` and `sensitivity`)."""
    if curvature not in CURVATURE_METHODS:
        raise ValueError(f"curvature = {curvature!r}: use 'fd', 'hvp' or None.")
    if curvature == "fd" and not fd:
        raise ValueError("curvature = 'fd' uses the finite-difference points; set fd=True or "
                         "use curvature='hvp' (or None).")
    if not (isinstance(top, int) and not isinstance(top, bool) and top >= 1):
        raise ValueError(f"{top_name} = {top!r} must be a positive integer (e.g. 3).")
    if not (isinstance(fd_step, (int, float)) and 0 < fd_step < 0.1):
        raise ValueError(f"fd_step = {fd_step!r} must be a small positive relative step "
                         "(e.g. 1e-3).")
    bad = sorted(set(fd_metrics) - {"objective", *D.CONSTRAINT_NAMES})
    if bad or isinstance(fd_metrics, str):
        raise ValueError(f"fd_metrics = {fd_metrics!r}: unknown {bad or fd_metrics}; give a "
                         f"tuple of objective, {', '.join(D.CONSTRAINT_NAMES)}.")


@dataclasses.dataclass(frozen=True)
class Settings:
    """How a sensitivity report is computed, defined once (`SETTINGS`): ``ambujax sensitivity``
    takes its defaults from it and `studies/sensitivity_report.py` runs it, so the two give the
    same objective and ranking of the same design.

    - `duration`: simulated time of every ride (s): 8 s, the design problem's
      (`ambujax.design.make_problem`, ``studies/design.toml``), so that the report's objective
      and margins are those the design was optimized and judged on. Shorter rides change them:
      on ``studies/designs/sof_mrac.toml`` the step's and the hump's peaks are the same at 4 s
      and 6 s to 4 figures, but a_w and the r.m.s. force are means over the whole ride (the
      composite objective 0.1518 at 4 s, 0.1539 at 6 s; the r.m.s. force of a 4 s ride of
      class C breaks a limit that the 8 s ride keeps).
    - `objective`: the objective differentiated (`ambujax.design.objective_weights`): ``"a_w"``,
      the default design problem's (``studies/design.toml``).
    - `dt`: controller sample interval (s).
    - `scenarios`: the rides (`ambujax.design.Scenario`); the optimizer's six by default.
    - `top`: rows of every ranked table (and entries of the command line's printout).
    - `fd_top`: entries of each metric in `fd_metrics` cross-checked by finite differences
      (and, of the objective, given a curvature).
    - `fd_metrics`: the metrics whose top entries are checked.
    - `fd_step`: relative finite-difference step (-).
    - `curvature`: ``"fd"``, ``"hvp"`` or None (`sensitivity`).

    `ValueError` names the field, its value and the fix for a bad setting; the duration, the
    sample interval and the scenarios are checked where the problem is built
    (`ambujax.design.make_problem`).
    """

    duration: float = 8.0
    objective: object = "a_w"
    dt: float = 1e-3
    scenarios: tuple = D.DEFAULT_SCENARIOS
    top: int = 10
    fd_top: int = 3
    fd_metrics: tuple = ("objective", "peak_force", "stroke")
    fd_step: float = 1e-3
    curvature: str | None = "fd"

    def __post_init__(self):
        _check_fd_options(self.fd_top, self.fd_metrics, self.fd_step, self.curvature,
                          top_name="Settings.fd_top")
        if not (isinstance(self.top, int) and not isinstance(self.top, bool) and self.top >= 1):
            raise ValueError(f"Settings.top = {self.top!r} must be a positive integer "
                             "(rows per table, e.g. 10).")
        if not self.scenarios:
            raise ValueError("Settings.scenarios is empty; give at least one "
                             "ambujax.design.Scenario.")


SETTINGS = Settings()
"""The sensitivity report's settings (see `Settings`)."""


def fd_agreement(ad, fd, value, step, *, rtol: float = FD_RTOL, noise: float = FD_NOISE):
    """Whether finite differences confirm reverse-mode derivatives of one metric.

    `ad`, `fd`: the derivatives ``∂J/∂p_i`` (unit of J per unit of p_i), NaN where not checked;
    `value`: the metric ``J``; `step`: the absolute steps ``h_i`` (unit of p_i). The difference
    quotient of evaluations with relative rounding noise `noise` has an error up to
    ``atol_i = 3 · noise · |J| / h_i`` (the Richardson combination of the steps ``h`` and
    ``h/2``); the check agrees where ``|fd − ad| ≤ rtol · |ad| + atol``, and where both are
    within ``atol`` of zero it says `FD_BELOW_NOISE` (no relative error is meaningful there).

    Returns ``(verdict, atol)``: arrays of `FD_AGREE`, `FD_MISMATCH`, `FD_BELOW_NOISE` (``""``
    where not checked) and of the noise floors.
    """
    ad, fd = np.asarray(ad, float), np.asarray(fd, float)
    step = np.broadcast_to(np.asarray(step, float), ad.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        atol = np.where(step > 0, 3.0 * noise * abs(float(value)) / step, np.nan)
    checked = np.isfinite(fd) & np.isfinite(ad) & np.isfinite(atol)
    err = np.abs(fd - ad)
    verdict = np.full(ad.shape, "", dtype=object)
    verdict[checked] = np.where(err[checked] <= rtol * np.abs(ad[checked]) + atol[checked],
                                FD_AGREE, FD_MISMATCH)
    below = checked & (np.maximum(np.abs(ad), np.abs(fd)) <= atol)
    verdict[below] = FD_BELOW_NOISE
    return verdict, atol


# ----------------------------------------------------------------------------------------------
# The differentiable map (physical parameters, design values) -> per-scenario metrics


def _scenario_metrics(problem: Problem, phys: P.Params, values: dict, batch, reference):
    """The seven `PER_SCENARIO` quantities (7,) and the status of one scenario (a slice of
    `problem.batch` and `problem.reference`), through `Problem.evaluate_design` on a
    one-scenario problem, for the design of physical `values` on the parameters `phys`."""
    one = jax.tree_util.tree_map(lambda x: x[None], batch)
    one = eqx.tree_at(lambda b: b.weight, one, jnp.ones_like(one.weight))
    sub = Problem(space=problem.space, batch=one,
                  reference={k: v[None] for k, v in reference.items()},
                  duration=problem.duration, dt=problem.dt, remat=problem.remat,
                  objective=problem.objective)  # the margin stays 0: g + 1 is value / limit
    space = problem.space
    obj, g, aux = sub.evaluate_design(space.params_of(values, phys),
                                      space.controller_of(values, phys))
    vec = jnp.concatenate([obj[None], aux["a_w"], aux["vdv"], g[0] + 1.0])
    return vec, aux["status"][0]


def _all_scenarios(problem, theta, unravel):
    phys, values = unravel(theta)
    return jax.vmap(lambda b, r: _scenario_metrics(problem, phys, values, b, r))(
        problem.batch, problem.reference)


_JACOBIAN_COMPILER_OPTIONS = {"xla_backend_optimization_level": 0}
"""The Jacobian is one large program that runs once per report: compiled with LLVM's
optimizations off (on top of `ambujax._xla.COMPILER_OPTIONS`) it compiles about 40 % faster and
runs about twice as long, which is the shorter total on CPU (measured on the project's 2-core
machine, before those options)."""


@_xla.jit(options=_JACOBIAN_COMPILER_OPTIONS)
def _jacobian(problem: Problem, phys: P.Params, values: dict):
    """Per-scenario quantities (S, 7), their Jacobian (S, 7, N) with respect to the flat
    vector of (phys, values), and the status (S,). One compiled function."""
    theta, unravel = ravel_pytree((phys, values))

    def one(b, r):
        def f(th):
            p, v = unravel(th)
            vec, status = _scenario_metrics(problem, p, v, b, r)
            return vec, (vec, status)

        jac, (vec, status) = jax.jacrev(f, has_aux=True)(theta)
        return vec, jac, status

    return jax.vmap(one)(problem.batch, problem.reference)


_FD_CHUNK = 4
"""Finite-difference points per compiled call (a fixed shape: one compilation)."""


@_xla.jit
def _evaluate_points(problem: Problem, phys: P.Params, values: dict, thetas):
    """Per-scenario quantities (C, S, 7) and status (C, S) at `_FD_CHUNK` flat points."""
    _, unravel = ravel_pytree((phys, values))
    return jax.vmap(lambda th: _all_scenarios(problem, th, unravel))(thetas)


@_xla.jit(options=_JACOBIAN_COMPILER_OPTIONS)
def _objective_hvp(problem: Problem, phys: P.Params, values: dict, tangents):
    """Exact ``(∇²J) t`` of the objective for each row of `tangents` (k, N)."""
    theta, unravel = ravel_pytree((phys, values))
    w = problem.batch.weight

    def objective(th):
        vec, _ = _all_scenarios(problem, th, unravel)
        return jnp.sum(w * vec[:, 0]) / jnp.sum(w)

    grad = jax.grad(objective)
    # Reverse over reverse: ∇(∇J · t). (Forward over reverse would need forward-mode rules for
    # the simulator's loop, which has reverse-mode rules only; see `ambujax.simulation`.)
    return jax.vmap(lambda t: jax.grad(lambda th: jnp.vdot(grad(th), t))(theta))(tangents)


# ----------------------------------------------------------------------------------------------
# Names, units and the flat parameter vector


def _element_names(name, shape):
    if not shape:
        return [name]
    return [f"{name}[{','.join(str(i) for i in idx)}]" for idx in np.ndindex(*shape)]


def _design_units(space, var, shape):
    """Per-element units of a design variable: a controller tunable's own (`Tunable.units`,
    e.g. the MRAC feedforward's 1/s and - columns), a parameter's from its metadata."""
    kind, target = resolve(var.name, space.controller_name)
    if kind == "controller":
        return space.spec.tunable(target).units(shape)
    n = int(np.prod(shape)) if shape else 1
    return [var.unit] * n


@dataclasses.dataclass(frozen=True)
class _Layout:
    """The flat vector of (physical params, design values): one row per scalar."""

    names: tuple
    kinds: tuple  # "physical", "design", "shadowed" (a physical leaf a design variable sets),
    # or "skipped"
    units: tuple
    descriptions: tuple
    theta: np.ndarray
    zero_scale: np.ndarray


def _layout(space, phys: P.Params, values: dict) -> _Layout:
    leaves, _ = jax.tree_util.tree_flatten_with_path((phys, values))
    variables = {v.name: v for v in space.variables}
    names, kinds, units, descs, theta, scale = [], [], [], [], [], []
    for path, leaf in leaves:
        arr = np.asarray(leaf, float)
        top = path[0].idx
        if top == 0:  # physical parameters
            parts = tuple(k.name for k in path[1:])
            name = ".".join(parts)
            meta = P.field_info(name)
            unit, doc = meta["unit"], meta["label"]
            if name in SKIPPED:
                kind = "skipped"
            elif name in variables:
                kind = "shadowed"
            else:
                kind = "physical"
            el_units = [unit] * arr.size
            el_scale = [ZERO_STEP_SCALE.get(name, 1.0)] * arr.size
        else:  # design values, keyed by variable name
            name = path[1].key
            var = variables[name]
            kind, doc = "design", f"design variable ({var.scale} scale, bounds "\
                f"{np.min(var.lower):.4g} to {np.max(var.upper):.4g})"
            el_units = _design_units(space, var, arr.shape)
            bound = np.maximum(np.abs(np.broadcast_to(np.asarray(var.lower, float), arr.shape)),
                               np.abs(np.broadcast_to(np.asarray(var.upper, float), arr.shape)))
            el_scale = list(np.ravel(bound))
        for el, u, s, x in zip(_element_names(name, arr.shape), el_units, el_scale,
                               np.ravel(arr)):
            names.append(el)
            kinds.append(kind)
            units.append(u)
            descs.append(doc)
            theta.append(float(x))
            scale.append(float(s))
    return _Layout(tuple(names), tuple(kinds), tuple(units), tuple(descs), np.asarray(theta),
                   np.asarray(scale))


# ----------------------------------------------------------------------------------------------
# The result


@dataclasses.dataclass
class Metric:
    """The sensitivities of one metric.

    `value` is the metric (its unit in `unit`); `derivative[i]` is ``∂J/∂p_i`` (unit of J per
    unit of p_i) and `elasticity[i]` ``(p_i/J) ∂J/∂p_i`` (-), NaN where ``p_i = 0`` or
    ``J = 0``. `fd_derivative` and `fd_rel_error` are the finite-difference check (NaN where not
    checked), `fd_check` its verdict (`fd_agreement`: `FD_AGREE`, `FD_MISMATCH`,
    `FD_BELOW_NOISE`; ``""`` where not checked) and `fd_noise` its noise floor (unit of
    `derivative`); `scenario` names the active scenario of a worst-case constraint.
    """

    name: str
    title: str
    unit: str
    value: float
    derivative: np.ndarray
    elasticity: np.ndarray
    scenario: str | None = None
    fd_derivative: np.ndarray | None = None
    fd_rel_error: np.ndarray | None = None
    fd_check: np.ndarray | None = None
    fd_noise: np.ndarray | None = None

    @property
    def defined(self) -> bool:
        """Whether the metric has elasticities (it is not exactly zero)."""
        return self.value != 0.0

    @property
    def margin(self) -> float | None:
        """A constraint's margin ``1 − c`` (`MARGIN_UNIT`: a fraction of the limit, positive
        inside it; the definition of `ambujax.design.evaluate`), of its smooth value ``c``;
        None for the objective and the comfort metrics."""
        return 1.0 - self.value if self.name in D.CONSTRAINT_NAMES else None


@dataclasses.dataclass
class Sensitivity:
    """All sensitivities at one design (see the module docstring). Entry ``i`` of every array is
    the parameter ``names[i]`` of kind ``kinds[i]`` (``"physical"`` or ``"design"``)."""

    names: tuple
    kinds: tuple
    units: tuple
    descriptions: tuple
    values: np.ndarray
    metrics: dict
    """metric name -> `Metric`: ``objective``, ``a_w[<scenario>]``, ``vdv[<scenario>]``,
    ``peak_force``, ``stroke``, ``motor_speed``, ``rms_force``."""
    curvature: list
    """Second derivatives of the objective along its top parameters: dicts with ``name``,
    ``second_derivative`` (unit of J per unit of p²), ``normalized`` κ (-), ``linear_range``
    ``|2E/κ|`` (-), ``method`` and, with both methods, ``fd_second_derivative``."""
    skipped: dict
    """Parameter name -> why it has no sensitivity."""
    settings: dict
    timing: dict

    def ranked(self, metric: str, top: int | None = None) -> list[dict]:
        """The entries of `metric` with a nonzero value, sorted by decreasing |elasticity|."""
        m = self.metrics[metric]
        idx = [i for i in range(len(self.names)) if self.values[i] != 0.0]
        if m.defined:
            idx.sort(key=lambda i: -abs(m.elasticity[i]))
        else:
            idx.sort(key=lambda i: -abs(m.derivative[i]))
        return [self._entry(m, i) for i in idx[:top]]

    def zero_valued(self, metric: str, top: int | None = None) -> list[dict]:
        """The entries of `metric` whose parameter is exactly zero (no elasticity by definition),
        sorted by decreasing |raw derivative|."""
        m = self.metrics[metric]
        idx = [i for i in range(len(self.names)) if self.values[i] == 0.0]
        idx.sort(key=lambda i: -abs(m.derivative[i]))
        return [self._entry(m, i) for i in idx[:top]]

    def _entry(self, m: Metric, i: int) -> dict:
        fd = None if m.fd_derivative is None else m.fd_derivative[i]
        err = None if m.fd_rel_error is None else m.fd_rel_error[i]
        check = None if m.fd_check is None else (m.fd_check[i] or None)
        e = m.elasticity[i]
        return {
            "name": self.names[i], "kind": self.kinds[i], "value": float(self.values[i]),
            "unit": self.units[i], "derivative": float(m.derivative[i]),
            "elasticity": None if not np.isfinite(e) else float(e),
            "fd_derivative": None if fd is None or not np.isfinite(fd) else float(fd),
            "fd_elasticity": (None if fd is None or not np.isfinite(fd) or not m.defined
                              or self.values[i] == 0.0
                              else float(self.values[i] / m.value * fd)),
            "fd_rel_error": None if err is None or not np.isfinite(err) else float(err),
            "fd_check": check,
        }

    def to_json(self) -> dict:
        """Every entry of every metric, as plain Python (for `ambujax.io.write_json`)."""
        return {
            "settings": self.settings,
            "timing_s": self.timing,
            "metrics": {k: {"title": m.title, "unit": m.unit, "value": m.value,
                            **({"margin": m.margin, "margin_unit": MARGIN_UNIT}
                               if m.margin is not None else {}),
                            "active_scenario": m.scenario, "has_elasticity": m.defined,
                            "ranked": self.ranked(k), "zero_valued": self.zero_valued(k)}
                        for k, m in self.metrics.items()},
            "curvature": self.curvature,
            "skipped": self.skipped,
            "parameters": [{"name": n, "kind": k, "value": float(v), "unit": u,
                            "description": d}
                           for n, k, v, u, d in zip(self.names, self.kinds, self.values,
                                                    self.units, self.descriptions)],
        }


def _elasticity(p, j, d):
    with np.errstate(divide="ignore", invalid="ignore"):
        e = p * d / j
    return np.where((p != 0.0) & (j != 0.0), e, np.nan)


def _rel_error(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    den = np.maximum(np.abs(a), np.abs(b))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, np.abs(a - b) / den, 0.0)


def sensitivity(problem: Problem, z: dict | None = None, *, top: int = SETTINGS.fd_top,
                fd: bool = True, fd_metrics=SETTINGS.fd_metrics,
                fd_step: float = SETTINGS.fd_step, curvature: str | None = SETTINGS.curvature,
                scenario_names=None, progress=None) -> Sensitivity:
    """Sensitivities of every metric to every physical parameter and design value at `z`.

    **Arguments:**

    - `problem`: a `Problem` (`ambujax.analysis.optimize.make_problem`).
    - `z`: the design's unconstrained vector (default: the space's initial design, the paper's).
    - `top`: how many of the top entries (by |elasticity|) of each metric in `fd_metrics` are
      cross-checked by finite differences (and the zero-valued parameter with the largest raw
      derivative of the objective), and of the objective get a curvature (`Settings.fd_top`).
      The defaults of this and the next options are `SETTINGS`'.
    - `fd`: run the finite-difference cross-check.
    - `fd_metrics`: the metrics whose top entries are checked; the check evaluates all metrics
      at those points, so every metric gets an FD value for the union of the checked entries.
    - `fd_step`: relative step (absolute for a zero parameter, times `ZERO_STEP_SCALE`); the
      check's verdict is `fd_agreement`'s.
    - `curvature`: ``"fd"`` (second differences from the FD points; needs `fd`), ``"hvp"``
      (exact Hessian-vector products, one more compilation; also reports the FD value when
      `fd`), or None.
    - `scenario_names`: names of the scenarios for the metric labels (default ``s0, s1, ...``).
    - `progress`: a function of a message string, called at each stage.

    **Returns:** a `Sensitivity`.
    """
    _check_fd_options(top, tuple(fd_metrics), fd_step, curvature, fd)
    say = progress or (lambda msg: None)
    space = problem.space
    z = space.initial() if z is None else z
    phys = space.base
    values = space.values(z)
    layout = _layout(space, phys, values)
    n_sc = int(problem.batch.weight.shape[0])
    names_sc = (tuple(scenario_names) if scenario_names is not None
                else tuple(f"s{i}" for i in range(n_sc)))
    if len(names_sc) != n_sc:
        raise ValueError(f"scenario_names: {len(names_sc)} names for {n_sc} scenarios; give "
                         "one name per scenario of the problem.")

    timing = {}
    t0 = time.perf_counter()
    say("reverse-mode Jacobian (compiles once per problem structure)")
    per, jac, status = jax.block_until_ready(_jacobian(problem, phys, values))
    per, jac, status = np.asarray(per), np.asarray(jac), np.asarray(status)
    timing["jacobian"] = time.perf_counter() - t0
    if not np.all(status == STATUS_OK):
        s = int(np.argmax(status != STATUS_OK))
        raise ValueError(f"the design does not simulate stably in scenario {names_sc[s]} "
                         f"({status_message(status[s])}); sensitivities are meaningless there. "
                         "Check the design file or the scenarios.")
    if not (np.all(np.isfinite(per)) and np.all(np.isfinite(jac))):
        raise FloatingPointError("the Jacobian is not finite; check the design and the "
                                 "simulation settings (dt, duration).")

    keep = np.array([k in ("physical", "design") for k in layout.kinds])
    w = np.asarray(problem.batch.weight, float)
    rows = _metric_rows(per, jac, w, names_sc)
    p = layout.theta[keep]
    metrics = {}
    for name, (value, d, s) in rows.items():
        base = name.split("[")[0]
        title = (_METRIC_TITLES.get(base) or
                 f"{'a_w' if base == 'a_w' else 'VDV'} on {name[len(base) + 1:-1]}")
        metrics[name] = Metric(
            name=name, title=title, unit=METRIC_UNITS[base], value=float(value),
            derivative=d[keep], elasticity=_elasticity(p, float(value), d[keep]),
            scenario=None if s is None or base in ("a_w", "vdv") else names_sc[s])
    sens = Sensitivity(
        names=tuple(n for n, k in zip(layout.names, keep) if k),
        kinds=tuple(x for x, k in zip(layout.kinds, keep) if k),
        units=tuple(x for x, k in zip(layout.units, keep) if k),
        descriptions=tuple(x for x, k in zip(layout.descriptions, keep) if k),
        values=p, metrics=metrics, curvature=[],
        skipped={**{n: r for n, r in SKIPPED.items() if n in layout.names or
                    any(x.startswith(n + "[") for x in layout.names)},
                 **{n: "set by the design variable of the same name (listed once, as the "
                       "design variable)"
                    for n, k in zip(layout.names, layout.kinds) if k == "shadowed"}},
        settings={"design": space.describe(z), "scenarios": list(names_sc),
                  "weights": w.tolist(), "duration_s": problem.duration, "dt_s": problem.dt,
                  "objective_weights": dict(problem.objective),
                  "fd": bool(fd), "fd_top": top, "fd_metrics": list(fd_metrics),
                  "fd_step": fd_step, "fd_rtol": FD_RTOL, "fd_noise": FD_NOISE,
                  "curvature": curvature},
        timing=timing)

    # Which entries to check: the top of each checked metric and of the objective, and the
    # zero-valued parameter with the largest raw derivative of the objective.
    checked = []
    for mname in dict.fromkeys(("objective",) + tuple(fd_metrics)):
        if metrics[mname].defined:
            for e in sens.ranked(mname, top):
                if e["name"] not in checked:
                    checked.append(e["name"])
    checked += [e["name"] for e in sens.zero_valued("objective", 1) if e["derivative"] != 0.0]
    idx_full = np.flatnonzero(keep)
    pos = {n: i for i, n in enumerate(sens.names)}
    sel = [pos[n] for n in checked]
    top_obj = [pos[e["name"]] for e in sens.ranked("objective", top)]

    fd_second = {}
    if fd and sel:
        t1 = time.perf_counter()
        say(f"finite-difference check of {len(sel)} parameters ({5 * len(sel)} points)")
        theta0 = layout.theta
        h = np.array([fd_step * (abs(theta0[idx_full[i]]) if theta0[idx_full[i]] != 0
                                 else layout.zero_scale[idx_full[i]]) for i in sel])
        pts = [theta0]
        for i, hi in zip(sel, h):
            for f in (1.0, -1.0, 0.5, -0.5):
                t = theta0.copy()
                t[idx_full[i]] += f * hi
                pts.append(t)
        vals, st = _run_points(problem, phys, values, np.asarray(pts))
        ok = np.all(st == STATUS_OK, axis=1)
        timing["finite_differences"] = time.perf_counter() - t1
        centre = _metric_values(vals[0], w, names_sc, rows)
        fd_d = {k: np.full(len(sens.names), np.nan) for k in metrics}
        for j, (i, hi) in enumerate(zip(sel, h)):
            block = slice(1 + 4 * j, 5 + 4 * j)
            good = bool(ok[0] and np.all(ok[block]))
            mv = [_metric_values(v, w, names_sc, rows) for v in vals[block]]
            for k in metrics:
                fp, fm, fp2, fm2 = (m[k] for m in mv)
                d1 = (fp - fm) / (2 * hi)
                d2 = (fp2 - fm2) / hi
                fd_d[k][i] = (4 * d2 - d1) / 3 if good else np.nan
                if k == "objective":
                    c1 = (fp - 2 * centre[k] + fm) / hi ** 2
                    c2 = (fp2 - 2 * centre[k] + fm2) / (0.5 * hi) ** 2
                    fd_second[i] = (4 * c2 - c1) / 3 if good else np.nan
        steps = np.full(len(sens.names), np.nan)
        steps[sel] = h
        for k, m in metrics.items():
            m.fd_derivative = fd_d[k]
            m.fd_check, m.fd_noise = fd_agreement(m.derivative, fd_d[k], m.value, steps)
            # A relative error means nothing below the noise floor: none is given there.
            m.fd_rel_error = np.where(np.isfinite(fd_d[k]) & (m.fd_check != FD_BELOW_NOISE),
                                      _rel_error(m.derivative, fd_d[k]), np.nan)

    hvp = {}
    if curvature == "hvp" and top_obj:
        t2 = time.perf_counter()
        say(f"Hessian-vector products along {len(top_obj)} parameters")
        tangents = np.zeros((len(top_obj), layout.theta.size))
        for r, i in enumerate(top_obj):
            tangents[r, idx_full[i]] = 1.0
        hv = np.asarray(_objective_hvp(problem, phys, values, jnp.asarray(tangents)))
        hvp = {i: float(hv[r, idx_full[i]]) for r, i in enumerate(top_obj)}
        timing["hvp"] = time.perf_counter() - t2
    if curvature is not None:
        m = metrics["objective"]
        for i in top_obj:
            second = hvp.get(i, fd_second.get(i, np.nan))
            kappa = p[i] ** 2 / m.value * second
            e = m.elasticity[i]
            entry = {"name": sens.names[i], "value": float(p[i]), "unit": sens.units[i],
                     "elasticity": float(e),
                     "second_derivative": float(second), "normalized": float(kappa),
                     "linear_range": (float(abs(2 * e / kappa)) if kappa != 0 and
                                      np.isfinite(kappa) else None),
                     "method": "hvp" if i in hvp else "fd"}
            if i in hvp and i in fd_second:
                entry["fd_second_derivative"] = float(fd_second[i])
                entry["fd_rel_error"] = float(_rel_error(second, fd_second[i]))
            sens.curvature.append(entry)
    timing["total"] = time.perf_counter() - t0
    return sens


def _metric_rows(per, jac, w, names_sc):
    """name -> (value, derivative (N,), scenario index or None) from per-scenario values (S, 7)
    and Jacobians (S, 7, N)."""
    rows = {"objective": (float(w @ per[:, 0] / w.sum()),
                          np.tensordot(w, jac[:, 0], axes=1) / w.sum(), None)}
    for k, q in ((1, "a_w"), (2, "vdv")):
        for s, n in enumerate(names_sc):
            rows[f"{q}[{n}]"] = (float(per[s, k]), jac[s, k], s)
    for j, c in enumerate(D.CONSTRAINT_NAMES):
        s = int(np.argmax(per[:, 3 + j]))
        rows[c] = (float(per[s, 3 + j]), jac[s, 3 + j], s)
    return rows


def _metric_values(per, w, names_sc, rows):
    """The same metrics from per-scenario values (S, 7); a worst case keeps the scenario that is
    active at the design (`rows`), so a difference quotient differentiates the same branch."""
    out = {"objective": float(w @ per[:, 0] / w.sum())}
    for k, q in ((1, "a_w"), (2, "vdv")):
        for s, n in enumerate(names_sc):
            out[f"{q}[{n}]"] = float(per[s, k])
    for j, c in enumerate(D.CONSTRAINT_NAMES):
        out[c] = float(per[rows[c][2], 3 + j])
    return out


def _run_points(problem, phys, values, pts):
    """Per-scenario quantities (n, S, 7) and status (n, S) at flat points (n, N), in chunks of
    `_FD_CHUNK` (the last padded with the first point)."""
    n = pts.shape[0]
    pad = (-n) % _FD_CHUNK
    pts = np.concatenate([pts, np.repeat(pts[:1], pad, axis=0)]) if pad else pts
    vals, st = [], []
    for k in range(0, pts.shape[0], _FD_CHUNK):
        v, s = _evaluate_points(problem, phys, values, jnp.asarray(pts[k:k + _FD_CHUNK]))
        vals.append(np.asarray(v))
        st.append(np.asarray(s))
    return np.concatenate(vals)[:n], np.concatenate(st)[:n]


# ----------------------------------------------------------------------------------------------
# Designs from files


def design_point(design: dict | None = None, controller: str | None = None):
    """The default design space of `controller` (default ``"mrac"``) around `design`, and the
    design's vector ``z``: ``(space, z)``, no compute.

    `design` maps names to physical values (as `ambujax.design.read_design` returns them): a
    default design variable takes its value (strictly inside its bounds); any other name that is
    a path into `Params` sets that physical parameter of the space's base parameters.
    """
    controller = D.DEFAULT_CONTROLLER if controller is None else controller
    design = dict(design or {})
    base = P.Params()
    defaults = {v.name for v in D.default_variables(base, controller)}
    for name, value in design.items():
        if name in defaults:
            continue
        kind, _ = resolve(name, controller)  # an unknown name lists the valid ones
        if kind == "controller":
            raise ValueError(f"design value {name!r}: not a variable of the default design "
                             f"space of {controller!r} ({', '.join(sorted(defaults))}).")
        base = P.set_path(base, name, np.asarray(value, float))
    P.validate(base)
    space = design_space(None, base, controller)
    return space, space.from_values({k: v for k, v in design.items() if k in defaults})


def problem_for_design(design: dict | None = None, scenarios=SETTINGS.scenarios, *,
                       duration=SETTINGS.duration, dt=SETTINGS.dt, remat=False,
                       controller: str | None = None, objective=SETTINGS.objective):
    """The default design space of `controller` around `design` (`design_point`: a physical
    parameter set by the design appears among the physical parameters) and a `Problem` on
    `scenarios` with rides of `duration` at the sample interval `dt` (s) and `objective`
    (defaults: `SETTINGS`); returns ``(problem, z)``.
    """
    space, z = design_point(design, controller)
    problem = D.make_problem(space, scenarios, duration=duration, dt=dt, remat=remat,
                             objective=objective)
    return problem, z


# ----------------------------------------------------------------------------------------------
# Aliased parameters


def aliases(sens: Sensitivity, rtol: float = 1e-7) -> list[list[tuple[str, int]]]:
    """Groups of parameters whose elasticities agree (or are opposite) on every metric, each as
    ``[(name, sign), ...]`` with the first one's sign +1: the model sees them only through one
    product of their powers."""
    rows = np.array([m.elasticity for m in sens.metrics.values() if m.defined])
    if rows.size == 0:
        return []
    cand = [i for i in range(len(sens.names))
            if sens.values[i] != 0 and np.all(np.isfinite(rows[:, i]))
            and np.max(np.abs(rows[:, i])) > 1e-6]
    groups, used = [], set()
    for a_pos, a in enumerate(cand):
        if a in used:
            continue
        group = [(sens.names[a], 1)]
        for b in cand[a_pos + 1:]:
            if b in used:
                continue
            for sign in (1, -1):
                if np.allclose(rows[:, b], sign * rows[:, a], rtol=rtol,
                               atol=rtol * np.max(np.abs(rows[:, a]))):
                    group.append((sens.names[b], sign))
                    used.add(b)
                    break
        if len(group) > 1:
            used.add(a)
            groups.append(group)
    return groups


# ----------------------------------------------------------------------------------------------
# Command line


def read_design_file(path) -> tuple[str, dict]:
    """`ambujax.design.read_design` (controller, values), with parse errors that name the
    file."""
    import tomllib

    try:
        return read_design(path)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"design file {path} is not valid TOML: {e}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"design file {path} is not valid JSON: {e}") from None
    except (AttributeError, TypeError) as e:  # valid syntax, wrong layout
        raise ValueError(f"design file {path} is not a design written by 'ambujax optimize' "
                         f"(one [variables.\"name\"] table with a value each): {e}") from None


def parse_scenario(text: str) -> D.Scenario:
    """A `Scenario` from its name, ``ROAD@KMH[/LOAD]`` (``watt@20/table5``, ``iso8608:C@60``)."""
    road, sep, rest = text.partition("@")
    speed, _, load = rest.partition("/")
    try:
        kmh = float(speed)
    except ValueError:
        kmh = None
    if not sep or not road or kmh is None:
        raise ValueError(f"scenario {text!r}: write ROAD@KMH[/LOAD], e.g. watt@20/table5 or "
                         "iso8608:C@60.")
    load = load or "nominal"
    if load not in P.LOAD_CASES:
        raise ValueError(f"scenario {text!r}: unknown load {load!r}; choose one of "
                         f"{', '.join(P.LOAD_CASES)}.")
    _road_numbers(road)  # raises on an unknown road
    return D.Scenario(road, kmh, load)
