"""Robustness check of a design: the rides it was not optimized on.

An optimized design is tuned to its scenario set, exactly measured, with two known loads. The
check re-simulates it, the controller unchanged (designed on the nominal parameters), where
those assumptions fail:

- **sensor noise and bias** (`NOISE`) on every channel the controller reads, in every scenario
  of the design problem;
- **a lighter and a heavier compartment**: its mass and inertias ×0.8 and ×1.2 (`MASS_FACTORS`),
  nominal payload, each road of the set at its speed;
- **other speeds on the Watt hump**: `HUMP_SPEEDS_KMH`, nominal and Table 5 load.

Each case reports the a_w cut against the non-isolated ambulance on the same ride and every
limit's margin ``1 − value / limit`` (the one convention of `ambujax.design.evaluate`; the r.m.s.
force counts on random roads only, as in the design problem). A failed ride has NaN margins and
its status. All cases run in one compiled program.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import _xla
from .. import params as P
from ..controllers import Passive
from ..design import CONSTRAINTS, DEFAULT_SCENARIOS, Scenario, constraint, scenario_batch
from ..design.evaluate import ride_limits, ride_outputs
from ..design.uncertainty import SENSOR_ERRORS
from ..report import fmt
from ..simulation import SensorNoise, simulate, status_message

NOISE = SENSOR_ERRORS
"""The check's sensor errors: our assumed noise and biases (`ambujax.design.uncertainty.
SENSOR_ERRORS`, where they are defined and explained)."""
MASS_FACTORS = (0.8, 1.2)
"""Factors on the compartment's mass and inertias (-): ±20 %."""
HUMP_SPEEDS_KMH = (10.0, 15.0, 20.0, 30.0, 40.0)
"""Speeds of the Watt-hump cases (km/h)."""


@dataclasses.dataclass(frozen=True)
class Case:
    """One ride of the check: a scenario, a factor on the compartment's mass and inertias, and
    whether the sensors carry `NOISE`."""

    scenario: Scenario
    mass_factor: float = 1.0
    noise: bool = False

    @property
    def name(self) -> str:
        extra = [f"mass x{self.mass_factor:g}"] if self.mass_factor != 1.0 else []
        return " ".join([self.scenario.name] + extra + (["noise"] if self.noise else []))


def cases(scenarios=DEFAULT_SCENARIOS) -> tuple:
    """The check's cases for a design problem on `scenarios` (module docstring)."""
    out = [Case(sc, noise=True) for sc in scenarios]
    seen = []
    for sc in scenarios:
        key = (sc.road, sc.speed_kmh, sc.lead_m)
        if key not in seen:
            seen.append(key)
            out += [Case(Scenario(sc.road, sc.speed_kmh, lead_m=sc.lead_m), f)
                    for f in MASS_FACTORS]
    out += [Case(Scenario("watt", v, load)) for v in HUMP_SPEEDS_KMH
            for load in ("nominal", "table5")]
    return tuple(out)


def _scaled(params: P.Params, factor):
    c = params.compartment
    return dataclasses.replace(params, compartment=dataclasses.replace(
        c, mass=c.mass * factor, i_yy=c.i_yy * factor, i_xx=c.i_xx * factor))


def _run(params, controller, group, duration, dt):
    """Every case of `group` in one compiled program, one case after another (`jax.lax.map`).
    A noiseless case carries `NOISE` scaled by 0 (exactly the noiseless reading: ``y + 0``), so
    noisy and noiseless rides share the program. Not `jax.vmap`: the cases differ in their
    parameters, so a vmapped batch would discretize every case's plant in batched CPU LAPACK
    kernels, which in jaxlib 0.10 can deadlock (seen here: a check that stopped at 0 % CPU
    and never finished; the same hang as in `ambujax.analysis.sweep`); the rides themselves
    take milliseconds, so nothing is lost by running them in turn."""
    batch = scenario_batch(tuple(c.scenario for c in group), params)
    factor = jnp.asarray([c.mass_factor for c in group], float)
    scale = jnp.asarray([1.0 if c.noise else 0.0 for c in group], float)

    def one(road, speed, m, dx, dy, f, s):
        p = P.with_payload(_scaled(params, f), m, dx, dy)
        noise = SensorNoise(std=s * NOISE.std, bias=s * NOISE.bias, seed=NOISE.seed)
        out = ride_outputs(simulate(p, road, controller, speed=speed, duration=duration, dt=dt,
                                    noise=noise), p)
        ref = ride_outputs(simulate(p, road, Passive(), config="nonisolated", speed=speed,
                                    duration=duration, dt=dt), p)
        out["reduction_a_w_pct"] = 100.0 * (1.0 - out["a_w"] / ref["a_w"])
        return out

    fn = _xla.jit(lambda xs: jax.lax.map(lambda x: one(*x), xs))
    out = fn((batch.road, batch.speed, batch.payload_mass, batch.payload_dx, batch.payload_dy,
              factor, scale))
    return {k: np.asarray(v) for k, v in out.items()}


def robustness_check(params: P.Params, controller, *, scenarios=DEFAULT_SCENARIOS,
                     duration=8.0, dt=1e-3) -> list:
    """Re-simulate the design — the vehicle `params` (nominal load) and its `controller` — in
    every case of `cases(scenarios)` (one compiled program).

    **Returns:** one dict per case: ``case``, ``road``, ``speed_kmh``, ``load``,
    ``mass_factor``, ``noise``, ``a_w`` (m/s²), ``reduction_a_w_pct``, ``margins`` (constraint
    name -> margin, a fraction of the limit; None where the limit does not apply),
    ``worst_margin``, ``limits_held`` and ``status`` (a failed ride: NaN margins and its
    reason).
    """
    all_cases = cases(scenarios)
    out = _run(params, controller, all_cases, duration, dt)
    rows = []
    for j, case in enumerate(all_cases):
        limits = ride_limits({k: v[j] for k, v in out.items()}, params, case.scenario.random)
        margins = {name: v["margin"] if v["applies"] else None for name, v in limits.items()}
        applied = [m for m in margins.values() if m is not None]
        status = int(out["status"][j])
        worst = float(np.min(applied))  # NaN where a ride failed
        rows.append({"case": case.name, "road": case.scenario.road,
                     "speed_kmh": case.scenario.speed_kmh, "load": case.scenario.load,
                     "mass_factor": case.mass_factor, "noise": case.noise,
                     "a_w": float(out["a_w"][j]),
                     "reduction_a_w_pct": float(out["reduction_a_w_pct"][j]),
                     "margins": margins, "worst_margin": worst,
                     "limits_held": bool(status == 0 and worst >= 0.0),
                     "status": "ok" if status == 0 else status_message(status)})
    return rows


def check_design(problem, z) -> list:
    """`robustness_check` of design `z` of the design problem `problem` (its vehicle and
    controller; the rides' duration and dt of the problem, the default scenario set)."""
    return robustness_check(problem.space.params(z), problem.space.controller(z),
                            duration=problem.duration, dt=problem.dt)


def summary(rows) -> dict:
    """The check in a few numbers: whether every limit held in every case, the worst margin
    and its case, and each limit's worst margin with its case."""
    per = {}
    for c in CONSTRAINTS:
        vals = [(r["margins"][c.name], r["case"]) for r in rows
                if r["margins"][c.name] is not None and np.isfinite(r["margins"][c.name])]
        if vals:
            m, where = min(vals)
            per[c.name] = {"worst_margin": m, "case": where}
    failed = [r["case"] for r in rows if r["status"] != "ok"]
    worst = min(rows, key=lambda r: r["worst_margin"] if np.isfinite(r["worst_margin"])
                else -np.inf)
    return {"all_limits_held": all(r["limits_held"] for r in rows),
            "worst_margin": worst["worst_margin"], "worst_case": worst["case"],
            "per_limit": per, "failed_rides": failed}


def markdown(rows) -> str:
    """The check as a Markdown table (margins in % of each limit, positive inside it)."""
    names = [c.name for c in CONSTRAINTS]
    head = ("| case | a_w (m/s²) | a_w cut | " + " | ".join(f"{c.label} margin"
                                                          for c in CONSTRAINTS)
            + " | limits held |")
    lines = [head, "|---|---:|---:|" + "---:|" * len(names) + "---|"]
    for r in rows:
        cells = []
        for n in names:
            m = r["margins"][n]
            cells.append("—" if m is None else ("failed" if not np.isfinite(m) else
                                                fmt.margin_pct(m)))
        held = "yes" if r["limits_held"] else ("no" if r["status"] == "ok" else r["status"])
        lines.append(f"| {r['case']} | {fmt.number(r['a_w'])} | {r['reduction_a_w_pct']:.1f} % | "
                     + " | ".join(cells) + f" | {held} |")
    return "\n".join(lines)


def report_text(rows) -> str:
    """The check in words and as a table (Markdown): whether every limit held, else the worst
    case and by how much each broken limit is exceeded."""
    s = summary(rows)
    if s["all_limits_held"]:
        head = (f"Every limit held in all {len(rows)} cases; the smallest {fmt.MARGIN} is "
                f"{fmt.margin_pct(s['worst_margin'])} ({s['worst_case']}).")
    else:
        broken = [f"the {constraint(name).label} (margin {fmt.margin_pct(v['worst_margin'])}, "
                  f"{v['case']})" for name, v in s["per_limit"].items()
                  if v["worst_margin"] < 0]
        held = sum(r["limits_held"] for r in rows)
        head = (f"Limits broken in {len(rows) - held} of {len(rows)} cases; the worst: "
                + "; ".join(broken) + ".")
        if s["failed_rides"]:
            head += f" Failed rides: {', '.join(s['failed_rides'])}."
    words = ("Cases: every design scenario with sensor noise and bias (`NOISE`), the compartment's "
             f"mass and inertias x{' and x'.join(f'{f:g}' for f in MASS_FACTORS)}, and the Watt "
             f"hump at {', '.join(f'{v:g}' for v in HUMP_SPEEDS_KMH)} km/h with both loads; "
             f"the controller is unchanged. {fmt.MARGIN[0].upper() + fmt.MARGIN[1:]}, in %, "
             "positive inside the limit; the r.m.s. force counts on random roads only.")
    return "\n\n".join([head, words, markdown(rows)])
