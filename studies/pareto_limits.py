"""Study: what comfort a stronger motor or a longer stroke buys (Pareto fronts).

The design optimizer is run once per value of the motor's peak-force limit (stroke held at
75 mm) and once per value of its stroke limit (peak force held at 1488 N), on the Watt hump at
20 km/h with the nominal and the Table 5 load — the scenario where the stroke binds. Writes
``OUT/pareto/``: ``pareto.md``, ``pareto.json``, ``pareto_force.png`` and ``pareto_stroke.png``.

By default each run is a short one (6 s rides, 60 iterations), so the fronts show the trend
rather than converged optima; ``--full`` uses 8 s rides and 150 iterations.

Run: ``python studies/pareto_limits.py [--out DIR] [--full]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ambujax import io
from ambujax import design as D
from ambujax.analysis import pareto
from ambujax.report import pareto as report_pareto
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)

FORCES = (800.0, 1100.0, 1488.0, 2000.0)
"""Peak-force limits of the force front (N)."""
STROKES = (0.050, 0.0625, 0.075, 0.090, 0.110)
"""Stroke limits of the stroke front (m)."""
SCENARIOS = (D.Scenario("watt", 20.0, "nominal"), D.Scenario("watt", 20.0, "table5"))


def run(out: Path, full: bool = False) -> dict:
    t0 = time.perf_counter()
    folder = Path(out) / "pareto"
    duration, iters = (8.0, 150) if full else (6.0, 60)
    problem = D.make_problem(scenarios=SCENARIOS, duration=duration)

    def progress(p):
        print(f"  limit {p['limit']:.4g}: mean a_w reduction {p['mean_reduction_pct']:.1f} %, "
              f"feasible {p['feasible']} ({p['wall_time_s']:.1f} s)", flush=True)

    fronts = {}
    for limit, values in (("peak_force", FORCES), ("stroke", STROKES)):
        fronts[limit] = pareto.limit_front(problem, limit, values, max_iter=iters,
                                           progress=progress)
        report_pareto.plot_front(fronts[limit], limit,
                                 folder / f"pareto_{limit.replace('peak_', '')}.png",
                                 title=f"Watt hump, 20 km/h: comfort against the {limit} limit")
    wall = time.perf_counter() - t0
    io.write_json(folder / "pareto.json", {"fronts": fronts, "duration_s": duration,
                                           "iterations": iters, "wall_time_s": wall})
    md = ["# Comfort against the motor's limits (Pareto fronts)", "",
          f"Each row is one design optimization ({iters} iterations, {duration:g} s rides) of "
          "the Watt hump at 20 km/h with the nominal and the Table 5 load, with one limit "
          "changed and every other limit at its rating. a_w reductions are against the "
          "non-isolated ambulance; 'all limits met' is checked by re-simulation.", "",
          "## Peak motor force (stroke limit 75 mm)", "",
          report_pareto.front_table(fronts["peak_force"], "peak_force"), "",
          "![force front](pareto/pareto_force.png)", "",
          "## Stroke (peak force 1488 N)", "",
          report_pareto.front_table(fronts["stroke"], "stroke"), "",
          "![stroke front](pareto/pareto_stroke.png)", "",
          f"_Study wall time {wall:.1f} s._", ""]
    io.atomic_write_text(folder / "pareto.md", "\n".join(md))
    io.atomic_write_text(Path(out) / "pareto_limits.md", "\n".join(md))
    return fronts


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--full", action="store_true", help="8 s rides and 150 iterations per point")
    args = ap.parse_args(argv)
    run(args.out, args.full)
    print((args.out / "pareto_limits.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
