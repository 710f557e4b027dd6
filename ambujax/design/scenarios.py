"""Scenarios: the weighted rides a design is judged on, stacked to run as one batch.

A `Scenario` is one ride — a road (``"step"``, ``"watt"``, ``"iso8608:CLASS[:SEED]"``), a
speed (km/h), a load (``"nominal"`` or ``"table5"``, which the controller, designed on the
nominal load, does not know), a weight in the objective and the flat run-up before the step or
the hump (`LEAD`, m). Every scenario is expressed with one
road structure — a `Composite` of a step, a Watt hump and an ISO 8608 road whose amplitudes are
per-scenario numbers (zero where absent) — and one payload slot, so that a whole set runs as
**one jitted, vmapped simulation** (`scenario_batch`). The default set is the step and the Watt
hump at 20 km/h and ISO 8608 class C at 60 km/h, each with the nominal and the Table 5 load.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _checks as C
from .. import params as P
from ..road import ISO8608, Composite, Step, WattHump, parse_road
from ..simulation import LoadSchedule


def _road_numbers(spec: str):
    """(step height m, hump height m, ISO level m³, seed) of a road spec."""
    if spec == "step":
        return 0.05, 0.0, 0.0, 0
    if spec == "watt":
        return 0.0, 0.1, 0.0, 0
    if spec.startswith("iso8608:"):
        road = parse_road(spec)  # the one parser of road specs: names a bad class or seed
        return 0.0, 0.0, float(road.g_d_n0), int(road.seed)
    raise ValueError(f"unknown scenario road {spec!r}; use step, watt or iso8608:CLASS[:SEED].")


LEAD = 1.0
"""Flat road (m) the front wheels cross before a step or a Watt hump begins, by default."""


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One ride: road (``"step"``, ``"watt"``, ``"iso8608:C[:seed]"``), speed (km/h), load
    (``"nominal"``, ``"table5"``), weight in the objective, and `lead_m`: the flat road (m)
    before the step or the hump (the vehicle starts levelled and at rest; a random road ignores
    it and fades in from flat ground over its run-in, `ambujax.road.RUN_IN`)."""

    road: str
    speed_kmh: float
    load: str = "nominal"
    weight: float = 1.0
    lead_m: float = LEAD

    def __post_init__(self):
        if not isinstance(self.road, str):
            raise ValueError(f"Scenario.road = {self.road!r} must be a road spec string (step, "
                             "watt or iso8608:CLASS[:SEED]).")
        _road_numbers(self.road)  # an unknown road fails here
        C.number("Scenario.speed_kmh", self.speed_kmh, C.POSITIVE, "km/h")
        C.choice("Scenario.load", self.load, P.LOAD_CASES)
        C.number("Scenario.weight", self.weight, C.NONNEGATIVE)
        C.number("Scenario.lead_m", self.lead_m, C.NONNEGATIVE, "m")

    @property
    def name(self):
        lead = "" if self.lead_m == LEAD or self.random else f"/lead {self.lead_m:g} m"
        return f"{self.road}@{self.speed_kmh:g}/{self.load}{lead}"

    @property
    def random(self):
        return self.road.startswith("iso8608")


DEFAULT_SCENARIOS = tuple(
    Scenario(road, speed, load)
    for road, speed in (("step", 20.0), ("watt", 20.0), ("iso8608:C", 60.0))
    for load in ("nominal", "table5")
)


class ScenarioBatch(eqx.Module):
    """The scenario set as stacked arrays (leading axis: scenario)."""

    road: Composite
    speed: jax.Array
    payload_mass: jax.Array
    payload_dx: jax.Array
    payload_dy: jax.Array
    weight: jax.Array
    random: jax.Array
    stiffness: jax.Array | None = None
    """Factor on the levelled air-spring rate per ride (-), or None: as designed."""
    bias: jax.Array | None = None
    """(S, 6) constant sensor bias per ride and `ambujax.sensors.Measurement` field, or None."""
    schedule: LoadSchedule | None = None
    """The payloads that join, leave and move during each ride (leaves with a leading ride
    axis), or None: the load stays as it started."""


def scenario_batch(scenarios=DEFAULT_SCENARIOS, params: P.Params | None = None) -> ScenarioBatch:
    """Stack `scenarios` into one batch (one road structure, one payload slot)."""
    params = P.Params() if params is None else params
    if not scenarios:
        raise ValueError("the scenario set is empty; give at least one Scenario.")
    roads, pay = [], []
    for sc in scenarios:
        if not sc.speed_kmh > 0:
            raise ValueError(f"scenario {sc.name}: speed {sc.speed_kmh} km/h must be positive.")
        if not sc.weight >= 0:
            raise ValueError(f"scenario {sc.name}: weight {sc.weight} must be >= 0.")
        h_step, h_hump, level, seed = _road_numbers(sc.road)
        lead = float(sc.lead_m)
        roads.append(Composite((Step(height=h_step, start=lead),
                                WattHump(height=h_hump, start=lead),
                                ISO8608(g_d_n0=level, seed=seed, track=params.geometry.track))))
        c = P.load_case(sc.load, params).compartment
        if c.payload_mass.shape != (1,):
            raise ValueError("scenario loads must have one payload slot.")
        pay.append((c.payload_mass[0], c.payload_dx[0], c.payload_dy[0]))
    road = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *roads)
    pay = np.asarray([[float(v) for v in p] for p in pay])
    return ScenarioBatch(
        road=road, speed=jnp.asarray([sc.speed_kmh / 3.6 for sc in scenarios]),
        payload_mass=jnp.asarray(pay[:, 0]), payload_dx=jnp.asarray(pay[:, 1]),
        payload_dy=jnp.asarray(pay[:, 2]),
        weight=jnp.asarray([sc.weight for sc in scenarios], float),
        random=jnp.asarray([sc.random for sc in scenarios]))
