"""Trade-off (Pareto) fronts of comfort against the motor's limits.

How much comfort does a stronger motor or a longer stroke buy? `limit_front` runs the design
optimizer (`ambujax.analysis.optimize`) once per value of one hardware limit — the motor's peak force
(N) or its stroke limit (m) — with everything else fixed, and collects the best feasible design of
each run. Every point of the front is an optimized design that meets *all* limits (the swept
one at its value) in every scenario, re-simulated without smoothing; a run that found no
feasible design is marked so. Because the optimizer keeps the best feasible iterate, a looser
limit can only give an objective as good as a tighter one *if both runs converge*; the plotted
front is the raw results, and the Markdown says how many iterations each point had.

The limits are dynamic leaves of the problem (`Problem.space.base.motor`), so the whole front
compiles the optimizer's step once: only the numbers change between runs.
"""

from __future__ import annotations

import time

import equinox as eqx
import numpy as np

from . import optimize as O
from .. import design as D
from .. import params as P
from ..design import constraint


def _limit(name, scale, label):
    path = constraint(name).limit  # the constraint's own limit (ambujax.design.CONSTRAINTS)
    return path, P.field_info(path)["unit"], scale, label


LIMITS = {
    "peak_force": _limit("peak_force", 1.0, "peak motor force limit (N)"),
    "stroke": _limit("stroke", 1e3, "stroke limit (mm)"),
}
"""Limits a front can be run over: name -> (Params path, unit, plot scale, axis label)."""


def _with_limit(problem: D.Problem, limit: str, value: float) -> D.Problem:
    base = P.set_path(problem.space.base, LIMITS[limit][0], float(value))
    return eqx.tree_at(lambda p: p.space.base, problem, base)


def limit_front(problem: D.Problem, limit: str, values, *, max_iter: int = 60,
                settings: O.ALSettings | None = None, progress=None,
                start: dict | None = None) -> list[dict]:
    """Optimize `problem` once per value of `limit` (``"peak_force"`` in N or ``"stroke"`` in
    m), each run started from the better of the space's initial design and `start` (an
    unconstrained design vector, e.g. an optimized design; `ambujax.analysis.optimize`'s
    start screening, under the point's limit); returns one dict per value: the limit, the objective, the mean a_w reduction over the
    scenarios (%), the worst a_w reduction, the achieved peak command force (N) and stroke (m)
    (maxima over the scenarios), whether every true constraint holds, and the wall time (s)."""
    if limit not in LIMITS:
        raise ValueError(f"unknown limit {limit!r}; choose from {', '.join(LIMITS)}.")
    values = [float(v) for v in values]
    if not values or not all(np.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"limit values {values} must be positive numbers ({LIMITS[limit][1]}).")
    points = []
    for v in values:
        t0 = time.perf_counter()
        prob = _with_limit(problem, limit, v)
        res = O.optimize(prob, max_iter=max_iter, settings=settings,
                         starts=None if start is None else [prob.space.initial(), start],
                         start_names=None if start is None else ["initial design",
                                                                 "given start"])
        f = res.final
        per = f["per_scenario"]
        points.append({
            "limit": v, "objective": f["objective"],
            "mean_reduction_pct": float(np.mean(per["reduction_a_w_pct"])),
            "worst_reduction_pct": float(np.min(per["reduction_a_w_pct"])),
            "max_force_cmd": float(np.max(per["max_force_cmd"])),
            "max_stroke": float(np.max(per["max_stroke"])),
            "feasible": bool(f["all_satisfied"] and f["feasible_iterate_found"]),
            "iterations": int(res.state.iteration), "wall_time_s": time.perf_counter() - t0,
        })
        if progress is not None:
            progress(points[-1])
    return points
