"""The uncertainty set of a design problem: what an ambulance carries and how it drifts.

A design tuned on two loads (the nominal compartment and the paper's Table 5 specialist, 78 kg
apart) is a fixed linear controller in effect: nothing it meets differs enough to need
adaptation. A real compartment carries anything from an empty stretcher to a heavy patient with
two attendants, people move and join during the ride, and the air springs' rate drifts with
pressure and temperature. `UncertaintySet` describes that range; `sample` draws seeded cases
from it, each one ride of the design problem, simulated in the same compiled batch as the
nominal scenarios (`ambujax.design.make_problem`, ``uncertainty=``):

- **road**: the nominal scenarios' roads and speeds in turn (case ``i`` takes road ``i mod R``),
  so every road meets the whole range of loads;
- **payload at the start**: `payload` kg (uniform) at a point drawn uniformly on the compartment
  floor (the AVI rectangle); it is there when the ride starts, so level control has settled
  with it;
- **load changes**: at each of the `changes` switch times (s) one event, drawn with equal
  chances: a person of `person` kg (uniform) *joins* at a random point on the floor, a person
  *leaves* (taken from the starting payload, as much of it as there is), or a person *moves*
  from the starting payload's point to a random point. Level control is slow: the changed
  weight is carried by the motors and the levelled springs (`ambujax.LoadSchedule`);
- **air-spring rate**: `stiffness` (uniform factor on the levelled rate,
  `ambujax.Params.air_spring.stiffness_factor`);
- **sensor bias**: a constant bias per `ambujax.sensors.Measurement` field, uniform in ±`bias`
  times the biases of `SENSOR_ERRORS` (the same on the four corners).

The controller is told none of it: it is built once, on the nominal parameters. The objective
takes the `statistic` of the per-ride comfort ratio over every ride of the batch (nominal
scenarios and sampled cases): ``"mean"`` (weighted; the nominal problem's), ``"worst"`` (the
largest) or ``"quantile"`` (`quantile`); every hardware limit is a constraint in every ride.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import _checks as C
from .. import params as P
from ..simulation import LoadSchedule, SensorNoise

SENSOR_ERRORS = SensorNoise(std=(1e-4, 5e-3, 2e-3, 2e-3, 0.05, 0.05),
                            bias=(5e-4, 0.0, 5e-3, 5e-3, 0.02, 0.02), seed=1)
"""The sensor errors we assume, per `ambujax.sensors.Measurement` field (stroke m, stroke rate
m/s, compartment and body velocity m/s, compartment and body acceleration m/s²): white noise of
0.1 mm, 5 mm/s, 2 mm/s, 2 mm/s, 0.05 m/s², 0.05 m/s² (one sample each) and biases of 0.5 mm,
0, 5 mm/s, 5 mm/s, 0.02 m/s², 0.02 m/s². Our assumption for an analogue Hall encoder on the
motor (the paper's), its differentiated rate and MEMS inertial units with integrated velocity;
the paper gives no sensor figures. Read by the robustness check and the uncertainty set."""

STATISTICS = ("mean", "worst", "quantile")
"""How the objective summarizes the per-ride comfort ratios of an uncertain problem."""
EVENTS = ("join", "leave", "move")
"""The load changes a case can draw at each switch time."""


@dataclasses.dataclass(frozen=True)
class UncertaintySet:
    """The range a design must hold over (module docstring); every field is documented in
    ``studies/uncertainty.toml``.

    - `cases`: sampled cases (rides) beside the nominal scenarios.
    - `seed`: seed of the draw (a fresh sample: another seed).
    - `payload`: (low, high) payload at the start (kg).
    - `person`: (low, high) mass of a person who joins, leaves or moves (kg).
    - `changes`: switch times of the load changes (s), increasing; () for none.
    - `stiffness`: (low, high) factor on the levelled air-spring rate (-).
    - `bias`: scale of the sensor biases of `SENSOR_ERRORS` (-; 0: none).
    - `statistic`: ``"mean"``, ``"worst"`` or ``"quantile"`` of the per-ride comfort ratios.
    - `quantile`: the quantile, in (0, 1), for ``statistic = "quantile"``.
    """

    cases: int = 24
    seed: int = 0
    payload: tuple = (0.0, 400.0)
    person: tuple = (60.0, 110.0)
    changes: tuple = (2.5, 5.0)
    stiffness: tuple = (0.7, 1.3)
    bias: float = 1.0
    statistic: str = "worst"
    quantile: float = 0.9

    def __post_init__(self):
        C.integer("uncertainty cases", self.cases, low=1)
        C.integer("uncertainty seed", self.seed, low=0)
        for name, rule, unit in (("payload", C.NONNEGATIVE, "kg"), ("person", C.POSITIVE, "kg"),
                                 ("stiffness", C.POSITIVE, "-")):
            pair = getattr(self, name)
            if not isinstance(pair, (tuple, list)) or len(pair) != 2:
                raise ValueError(f"uncertainty {name} = {pair!r} must be a pair [low, high] "
                                 f"({unit}).")
            lo = C.number(f"uncertainty {name}[0]", pair[0], rule, unit)
            hi = C.number(f"uncertainty {name}[1]", pair[1], rule, unit)
            if hi < lo:
                raise ValueError(f"uncertainty {name} = {list(pair)}: the high end {hi:g} is "
                                 f"below the low end {lo:g}.")
            object.__setattr__(self, name, (lo, hi))
        if not isinstance(self.changes, (tuple, list)):
            raise ValueError(f"uncertainty changes = {self.changes!r} must be a list of switch "
                             "times (s).")
        times = tuple(C.number(f"uncertainty changes[{i}]", t, C.POSITIVE, "s")
                      for i, t in enumerate(self.changes))
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError(f"uncertainty changes = {list(times)} must be strictly increasing.")
        object.__setattr__(self, "changes", times)
        most = self.payload[1] + len(times) * self.person[1]
        if most > P.PAYLOAD_RATING:
            raise ValueError(
                f"uncertainty payload = {list(self.payload)} kg with a person of up to "
                f"{self.person[1]:g} kg joining at each of the {len(times)} changes can load the "
                f"compartment with {most:g} kg, above its rated payload PAYLOAD_RATING = "
                f"{P.PAYLOAD_RATING:g} kg (ambujax.params): not plausible; a typo, or check the "
                "units (kg).")
        C.number("uncertainty bias", self.bias, C.NONNEGATIVE, "-",
                 "It scales the sensor biases we assume (1: as assumed, 0: none).")
        C.choice("uncertainty statistic", self.statistic, STATISTICS)
        C.number("uncertainty quantile", self.quantile, C.Range(0.0, 1.0, low_open=True, high_open=True), "-")


@dataclasses.dataclass(frozen=True)
class Cases:
    """Drawn cases as arrays (leading axis: case), ready to stack beside the nominal scenarios.

    - `road_index`: the nominal road (index into the distinct (road, speed) pairs) of each case.
    - `start_mass`, `start_dx`, `start_dy`: the payload at the start (kg, m, m).
    - `schedule_mass` (cases, k + 1, k + 1), `schedule_dx`, `schedule_dy` (cases, k + 1): the
      load changes as `ambujax.LoadSchedule` data (None without load changes); point 0 is the
      starting payload's.
    - `events`: (cases, k) the event drawn at each switch (`EVENTS`).
    - `stiffness`: (cases,) factor on the air-spring rate; `bias`: (cases, 6) sensor biases.
    """

    road_index: np.ndarray
    schedule_mass: np.ndarray
    schedule_dx: np.ndarray
    schedule_dy: np.ndarray
    events: tuple
    stiffness: np.ndarray
    bias: np.ndarray
    start_mass: np.ndarray
    start_dx: np.ndarray
    start_dy: np.ndarray

    def vehicle_payload(self) -> tuple:
        """``(mass, dx, dy)`` of the payload held by the vehicle itself: the starting payload
        without load changes; nothing (it is point 0 of the schedule) with them."""
        if self.schedule_mass is None:
            return self.start_mass, self.start_dx, self.start_dy
        zero = np.zeros_like(self.start_mass)
        return zero, zero, zero


def _floor_point(rng, params, n=None):
    g = params.geometry
    half_l, half_w = 0.5 * float(g.avi_length), 0.5 * float(g.avi_width)
    return rng.uniform(-half_l, half_l, n), rng.uniform(-half_w, half_w, n)


def sample(u: UncertaintySet, n_roads: int, params: P.Params | None = None) -> Cases:
    """Draw `u.cases` cases (module docstring) for a problem with `n_roads` distinct nominal
    roads, on the vehicle `params` (its floor; default the paper's).

    With load changes, the starting payload stands at point 0 of the schedule (stretch 0 is
    levelled, so it is the same as a payload of the vehicle) and the vehicle's own payload slot
    is empty; point ``j`` (1 … k) is where the person of event ``j`` joins or moves to. Without
    load changes, the payload is the vehicle's and there is no schedule."""
    params = P.Params() if params is None else params
    rng = np.random.default_rng(u.seed)
    n, k = u.cases, len(u.changes)
    road_index = np.arange(n) % n_roads
    pm = rng.uniform(*u.payload, n)
    px, py = _floor_point(rng, params, n)
    mass = np.zeros((n, k + 1, k + 1))
    sx, sy = np.zeros((n, k + 1)), np.zeros((n, k + 1))
    sx[:, 0], sy[:, 0] = px, py
    events = []
    for i in range(n):
        now = np.zeros(k + 1)
        now[0] = pm[i]
        mass[i, 0] = now
        ev = []
        for j in range(k):
            e = EVENTS[int(rng.integers(len(EVENTS)))]
            m = rng.uniform(*u.person)
            sx[i, j + 1], sy[i, j + 1] = _floor_point(rng, params)
            if e == "join":
                now[j + 1] = m
            else:  # leave or move: a person from the starting payload, as much as is there
                d = min(m, now[0])
                now[0] -= d
                if e == "move":
                    now[j + 1] = d
            mass[i, j + 1] = now
            ev.append(e)
        events.append(tuple(ev))
    stiffness = rng.uniform(*u.stiffness, n)
    bias = (rng.uniform(-1.0, 1.0, (n, 6)) * u.bias
            * np.asarray(SENSOR_ERRORS.bias, float)[None, :])
    if not k:
        mass, sx, sy = None, None, None
    return Cases(road_index=road_index, schedule_mass=mass, schedule_dx=sx, schedule_dy=sy,
                 events=tuple(events), stiffness=stiffness, bias=bias, start_mass=pm,
                 start_dx=px, start_dy=py)


def case_names(u: UncertaintySet, cases: Cases, roads) -> tuple:
    """Names of the sampled cases: ``case 03: watt@20 +243 kg, join, move, k x1.12``."""
    out = []
    for i in range(u.cases):
        road, speed = roads[int(cases.road_index[i])][:2]
        ev = ", ".join(cases.events[i]) if cases.events[i] else "no change"
        out.append(f"case {i + 1:02d}: {road}@{speed:g} +{cases.start_mass[i]:.0f} kg, {ev}, "
                   f"k x{cases.stiffness[i]:.2f}")
    return tuple(out)


def uncertain_batch(u: UncertaintySet, scenarios, params: P.Params, duration: float,
                    dt: float):
    """The scenario batch of `scenarios` followed by `u`'s sampled cases (one structure: every
    ride has the factor on the air-spring rate, the sensor bias and, with load changes, the
    schedule; the nominal scenarios have 1, 0 and no change). Every case's vehicle is checked
    on concrete values (`ambujax.validation.check_load_change`) before anything is simulated.

    **Returns:** ``(batch, names)``.
    """
    from .. import validation as _validation
    from .scenarios import Scenario, scenario_batch

    for t in u.changes:
        if not t < duration:
            raise ValueError(f"uncertainty changes: the switch time {t:g} s must lie inside the "
                             f"ride (0, {duration:g}) s.")
    roads = list(dict.fromkeys((sc.road, sc.speed_kmh, sc.lead_m) for sc in scenarios))
    cases = sample(u, len(roads), params)
    extra = [Scenario(road, speed, "nominal", lead_m=lead)
             for road, speed, lead in (roads[int(i)] for i in cases.road_index)]
    batch = scenario_batch(tuple(scenarios) + tuple(extra), params)
    s0 = len(scenarios)

    def cat(nominal, sampled):
        return jnp.asarray(np.concatenate([np.asarray(nominal, float),
                                           np.asarray(sampled, float)]))

    vm, vx, vy = cases.vehicle_payload()
    fields = dict(
        road=batch.road, speed=batch.speed,
        payload_mass=cat(batch.payload_mass[:s0], vm),
        payload_dx=cat(batch.payload_dx[:s0], vx),
        payload_dy=cat(batch.payload_dy[:s0], vy),
        weight=batch.weight, random=batch.random,
        stiffness=cat(np.ones(s0), cases.stiffness),
        bias=cat(np.zeros((s0, 6)), cases.bias))
    schedule = None
    for i in range(u.cases if not u.changes else 0):  # concrete checks, before any compute
        try:
            P.validate(P.with_payload(params, vm[i], vx[i], vy[i]))
        except ValueError as e:
            raise ValueError(f"uncertainty case {i + 1}: {e}") from None
    if u.changes:
        k = len(u.changes)
        rides = [LoadSchedule(times=u.changes, mass=np.zeros((k + 1, k + 1)),
                              dx=np.zeros(k + 1), dy=np.zeros(k + 1))] * s0
        for i in range(u.cases):  # concrete checks, before any compute
            one = LoadSchedule(times=u.changes, mass=cases.schedule_mass[i],
                               dx=cases.schedule_dx[i], dy=cases.schedule_dy[i])
            p = P.set_path(params, "air_spring.stiffness_factor",
                           jnp.asarray(cases.stiffness[i]))
            _validation.check_load_change(p, one, duration, dt)
            rides.append(one)
        schedule = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *rides)
    fields["schedule"] = schedule
    names = tuple(sc.name for sc in scenarios) + case_names(u, cases, roads)
    return type(batch)(**fields), names

