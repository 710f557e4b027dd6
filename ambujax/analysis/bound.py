"""The non-causal bound: the best ride that any controller could give inside the same limits.

A controller acts on what its sensors have measured so far. Knowing the whole ride in advance —
the road, the speed, the load — the best the motors can do is a **force schedule**: for every
scenario, the four commanded motor forces at every sample, chosen with the whole ride in view.
Any controller's ride is one such schedule (its commands replayed open loop give the same ride,
bit for bit: `ambujax.simulate`'s `feedforward`), so with the same hardware variables free (the
air spring and damper of the design space) the best schedule is an upper bound on the comfort of
every controller — static or dynamic, linear or adaptive — on the same scenarios, under the same
limits (peak commanded force, stroke, motor speed, r.m.s. force on random roads) and the same
required margin.

`bound_problem` turns a design `Problem` into a `BoundProblem`: the same scenarios, reference,
objective, limits and margin, evaluated through the same pipeline
(`ambujax.design.Problem.evaluate_design`) with the motors commanded by the schedule alone
(`ambujax.Passive` plus the feedforward). Its variables are the problem's hardware variables and
the schedule, in units of the motors' peak force; the schedule is piecewise linear between knots
every `knot` samples (``knot=1``: one value per sample, the exact superset of every controller's
commands). `BoundProblem` is optimized by the design optimizer itself
(`ambujax.analysis.optimize.optimize`, the same augmented Lagrangian and feasibility rule), so
the bound and the designs it bounds are judged by one definition of the objective and the
limits.

It is a bound as far as the optimizer converges: the reported value is the best feasible
schedule found, an *achievable* non-causal ride. Started from the replay of a causal design
(`start=`), it can only be at least as good as that design (the optimizer keeps the best
feasible iterate, and the start is one). For a fixed vehicle the problem is nearly convex (the
plant is linear; only the motors' smooth saturation above 80 % of the peak force is not), so
the optimizer's answer approaches the true optimum as it converges. Like every design on the
same scenarios, the schedule is judged over the ride's duration only: it may start with a force
at the first sample and leave the compartment off centre at the end.

**Preview-limited bound.** ``bound_problem(..., preview=d)`` keeps the schedule at zero until
the first sample at which a controller looking `d` metres ahead of its front axle could know
that the road is not flat: on a road that starts flat and meets a single feature (the step,
the Watt hump) every causal controller at rest commands no force before that sample (its
readings are those of the levelled vehicle at rest), whatever it does after. From that sample
on the schedule is free, knowing the rest of the feature — so this too is an upper bound on
the comfort of every controller that looks at most `d` ahead of the front wheels, wheelbase
preview to the rear axle included (the rear wheels' road is then known from the front axle's
passage). ``preview=0`` bounds every controller that measures the road at its own front axle
at the earliest; a larger `d`, a look-ahead road sensor. A random road, faded in from
`s = 0`, leaves the flat within the first samples, so the mask is (all but) empty and the bound
is the non-causal one: the information structure of a stochastic road is not a start time.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _xla
from .. import params as P
from ..controllers import Passive
from ..design import Problem
from ..design.space import DesignSpace, resolve

SCHEDULE = "schedule"
"""Name of the force schedule among the bound's variables."""


class ScheduleSpace(eqx.Module):
    """The bound's variables: the vehicle's hardware variables (a `DesignSpace` of the passive
    controller) and the force schedule, ``(S, K, 4)`` knot values in units of the motors' peak
    force (unconstrained: the peak-force limit is a constraint, not a bound)."""

    vehicle: DesignSpace
    start: dict
    """The initial unconstrained vector: ``{"vehicle": ..., "schedule": (S, K, 4)}``."""
    n_steps: int = eqx.field(static=True)
    knot: int = eqx.field(static=True)
    """Samples between knots (1: one value per sample)."""
    force_scale: float = eqx.field(static=True)
    """Force of one schedule unit (N): the base vehicle's peak motor force."""
    mask: jax.Array | None = None
    """(S, N) 1 from the sample the road's first feature can be known on, 0 before (a
    preview-limited bound), or None: every sample free (the non-causal bound)."""

    @property
    def n_knots(self) -> int:
        return n_knots(self.n_steps, self.knot)

    def initial(self) -> dict:
        return self.start

    def params(self, z) -> P.Params:
        return self.vehicle.params(z["vehicle"])

    def controller(self, z):
        return Passive()

    def feedforward(self, z):
        """The (S, N, 4) commanded forces (N) of `z`'s schedule: linear between the knots."""
        u = z[SCHEDULE] * self.force_scale
        if self.knot != 1:
            a = jnp.arange(self.knot, dtype=u.dtype) / self.knot
            seg = (u[:, :-1, None, :] * (1.0 - a)[None, None, :, None]
                   + u[:, 1:, None, :] * a[None, None, :, None])
            s = u.shape[0]
            u = jnp.concatenate([seg.reshape(s, -1, 4), u[:, -1:]], axis=1)[:, :self.n_steps]
        return u if self.mask is None else u * self.mask[:, :, None]

    def describe(self, z) -> dict:
        """The hardware variables (as `DesignSpace.describe`) and the schedule's largest
        commanded force; the schedule itself is not put into every log record (the
        checkpoints hold it, and ``studies/bound.py`` writes it as NPZ)."""
        out = self.vehicle.describe(z["vehicle"])
        out["schedule.max_force"] = {
            "value": float(jnp.max(jnp.abs(self.feedforward(z)))), "unit": "N",
            "lower": None, "upper": None, "scale": "linear"}
        return out


def n_knots(n_steps: int, knot: int) -> int:
    """Knots of a schedule of `n_steps` samples with a knot every `knot` samples, the first at
    sample 0 and the last at or after the last sample (each knot acts on some sample)."""
    return n_steps if knot == 1 else -(-(n_steps - 1) // knot) + 1


class BoundProblem(eqx.Module):
    """The non-causal bound of a design `Problem` (module docstring): the optimizer's problem
    interface (`space`, `evaluate`, `margin`)."""

    problem: Problem
    space: ScheduleSpace

    @property
    def margin(self):
        return self.problem.margin

    def rides(self, z):
        """The trajectories of schedule `z` in every scenario."""
        return self.problem.rides(self.space.params(z), Passive(),
                                  feedforward=self.space.feedforward(z))

    def evaluate(self, z):
        return self.problem.evaluate_design(self.space.params(z), Passive(),
                                            self.space.feedforward(z))


def _vehicle_space(problem: Problem) -> DesignSpace:
    ctrl = problem.space.controller_name
    hardware = tuple(v for v in problem.space.variables if resolve(v.name, ctrl)[0] == "param")
    return DesignSpace(variables=hardware, base=problem.space.base, controller_name="passive")


def _fit_knots(forces, knot: int, n_steps: int):
    """Knot values whose linear interpolation is closest (least squares) to `forces`
    (S, N, 4); exact for ``knot=1``."""
    if knot == 1:
        return forces
    k = n_knots(n_steps, knot)
    a = np.arange(knot) / knot
    basis = np.zeros(((k - 1) * knot + 1, k))
    for i in range(k - 1):
        basis[i * knot:(i + 1) * knot, i] = 1.0 - a
        basis[i * knot:(i + 1) * knot, i + 1] = a
    basis[-1, -1] = 1.0
    basis = basis[:n_steps]
    sol, *_ = np.linalg.lstsq(basis, np.moveaxis(np.asarray(forces), 1, 0).reshape(n_steps, -1),
                              rcond=None)
    return np.moveaxis(sol.reshape(k, forces.shape[0], 4), 0, 1)


FLAT = 1e-9
"""Road height (m) below which the road under a wheel counts as flat (`information_start`)."""


def information_start(problem: Problem, preview: float) -> np.ndarray:
    """Per scenario, the first sample at which a controller looking `preview` metres ahead of
    its front axle could know the road is not flat: the first sample with a road height above
    `FLAT` under either front wheel ``preview / speed`` later (within the first samples on a
    random road, which rises from `s = 0`). Concrete: computed from the scenario batch's roads."""
    from ..road import wheel_inputs

    batch, n, dt = problem.batch, problem.n_steps, problem.dt
    wheelbase = float(problem.space.base.geometry.wheelbase)
    starts = []
    for i in range(int(batch.speed.shape[0])):
        road = jax.tree_util.tree_map(lambda x: x[i], batch.road)
        v = float(batch.speed[i])
        t = np.arange(n) * dt + float(preview) / v
        z = np.asarray(wheel_inputs(road, v, wheelbase, jnp.asarray(t)))[:, :2]
        hit = np.flatnonzero(np.any(np.abs(z) > FLAT, axis=1))
        starts.append(int(hit[0]) if hit.size else n)
    return np.asarray(starts)


@_xla.jit
def _commands(problem: Problem, params, controller):
    return problem.rides(params, controller).force_cmd


def bound_problem(problem: Problem, *, knot: int = 1, start=None,
                  preview: float | None = None) -> BoundProblem:
    """The non-causal bound of `problem` (module docstring).

    - `knot`: samples between the schedule's knots (1: every sample).
    - `start`: ``(params, controller)`` of a design to start from: its hardware variables and
      the replay of its commanded forces in every scenario (fitted to the knots, masked as the
      bound is); None starts from the problem's initial hardware and no force.
    - `preview`: None for the non-causal bound; a distance (m) >= 0 ahead of the front axle for
      the preview-limited bound (module docstring): no force before the first sample at which
      a controller looking that far ahead could know the road's first feature.
    """
    if isinstance(knot, bool) or not isinstance(knot, int) or knot < 1:
        raise ValueError(f"knot = {knot!r} must be a whole number of samples >= 1 (1: one "
                         "schedule value per sample).")
    if preview is not None and not (isinstance(preview, (int, float))
                                    and not isinstance(preview, bool) and preview >= 0
                                    and np.isfinite(preview)):
        raise ValueError(f"preview = {preview!r} must be a distance (m) >= 0 ahead of the front "
                         "axle (0: the road known at the front wheels), or None for the "
                         "non-causal bound.")
    n = problem.n_steps
    if knot >= n:
        raise ValueError(f"knot = {knot} samples is not shorter than the ride ({n} samples); "
                         "choose a knot interval of a few samples (e.g. 5).")
    vehicle = _vehicle_space(problem)
    scale = float(problem.space.base.motor.peak_force)
    s = int(problem.batch.speed.shape[0])
    mask = None
    if preview is not None:
        first = information_start(problem, preview)
        mask = (np.arange(n)[None, :] >= first[:, None]).astype(float)
    if start is None:
        zv = vehicle.initial()
        u = np.zeros((s, n_knots(n, knot), 4))
    else:
        params, controller = start
        zv = vehicle.from_values({v.name: np.asarray(P.get_path(params, v.name))
                                  for v in vehicle.variables})
        forces = np.asarray(_commands(problem, params, controller))
        if mask is not None:
            forces = forces * mask[:, :, None]
        u = _fit_knots(forces, knot, n) / scale
    z0 = {"vehicle": zv, SCHEDULE: jnp.asarray(u, float)}
    return BoundProblem(problem=problem, space=ScheduleSpace(
        vehicle=vehicle, start=z0, n_steps=n, knot=knot, force_scale=scale,
        mask=None if mask is None else jnp.asarray(mask)))


def signature(problem: Problem) -> dict:
    """What a bound depends on, JSON-able: the scenario batch (its fingerprint), the ride
    length and sample interval, the required margin, every limit's value and the hardware
    variables with their bounds. Two problems with the same signature have the same bound
    (for the same objective)."""
    from ..design import CONSTRAINTS
    from ..io.recorder import config_hash

    base = problem.space.base
    vehicle = _vehicle_space(problem)
    return {
        "scenarios": config_hash([np.asarray(x).tolist()
                                  for x in jax.tree_util.tree_leaves(problem.batch)]),
        "duration": problem.duration, "dt": problem.dt, "margin": float(problem.margin),
        "limits": {c.limit: float(P.get_path(base, c.limit)) for c in CONSTRAINTS},
        "hardware": {v.name: [np.asarray(v.lower).tolist(), np.asarray(v.upper).tolist()]
                     for v in vehicle.variables},
    }


def differences(recorded: dict, problem: Problem) -> list[str]:
    """The entries of a recorded `signature` that differ from `problem`'s (empty: the recorded
    bound is this problem's)."""
    now = signature(problem)
    return [k for k in sorted(set(now) | set(recorded)) if now.get(k) != recorded.get(k)]
