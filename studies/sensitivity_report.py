"""Study: which physical parameters and design variables matter most for comfort and the limits.

At a design (default: the paper's; the main job passes ``results/optimize/design.toml`` when the
optimization has run), differentiates the objective, every scenario's a_w and VDV and the four
worst-case smooth constraints with respect to every physical parameter and design variable
(`ambujax.analysis.sensitivity`), cross-checks the top entries of comfort, peak force and stroke by
finite differences, and writes into OUT: ``sensitivity.md`` (the section `run_all` collects),
``sensitivity.html`` (self-contained), ``sensitivity.json`` (every elasticity) and the tornado
figures ``sensitivity_<metric>.png``.

The settings are `ambujax.analysis.sensitivity.SETTINGS`, the same as ``ambujax sensitivity``'s
defaults (4 s rides, why in `Settings`), so the study and the command line give the same report
of the same design; ``--duration`` overrides the ride length (and the report says so).

Run: ``python studies/sensitivity_report.py [--out DIR] [--design FILE] [--duration S]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from ambujax import io
from ambujax.analysis import sensitivity as SE
from ambujax.report import sensitivity as SR
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)


def run(out: Path, design=None, settings: SE.Settings = SE.SETTINGS) -> dict:
    """Write the sensitivity report of `design` into `out` with `settings`; returns a summary
    dict.

    `design`: a design file (``design.toml``/``design.json`` from ``ambujax optimize``), a dict
    name -> physical value, or None for the paper's design.
    """
    t0 = time.perf_counter()
    out = Path(out)
    source = "the paper's design"
    if isinstance(design, (str, Path)):
        source = str(design)
        controller, design = SE.read_design_file(design)
    else:
        controller = None
    problem, z = SE.problem_for_design(design, settings.scenarios, duration=settings.duration,
                                       dt=settings.dt, controller=controller)
    t_problem = time.perf_counter() - t0
    sens = SE.sensitivity(problem, z, top=settings.fd_top, fd_metrics=settings.fd_metrics,
                          fd_step=settings.fd_step, curvature=settings.curvature,
                          scenario_names=[s.name for s in settings.scenarios],
                          progress=lambda msg: print(f"  {msg}", flush=True))
    sens.settings["design_file"] = source
    sens.timing["problem"] = t_problem
    written = SR.write_report(sens, out, html_page=True, top=settings.top)
    wall = time.perf_counter() - t0
    # The section run_all collects: the report plus the study's own wall time and source.
    md = (out / "sensitivity.md").read_text()
    md += (f"\nDesign: {source}. Study wall time {wall:.1f} s (problem set-up {t_problem:.1f} s, "
           f"Jacobian {sens.timing['jacobian']:.1f} s, finite differences "
           f"{sens.timing.get('finite_differences', 0.0):.1f} s, including compilation).\n")
    io.atomic_write_text(out / "sensitivity.md", md)
    return {
        "design": source,
        "wall_time_s": wall,
        "timing_s": sens.timing,
        "objective": sens.metrics["objective"].value,
        "top": {metric: sens.ranked(metric, settings.top) for _, metric in SR.FAMILIES},
        "written": [str(p) for p in written.values()],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--design", type=Path, default=None)
    ap.add_argument("--duration", type=float, default=SE.SETTINGS.duration,
                    help="simulated time of every ride (s)")
    args = ap.parse_args(argv)
    res = run(args.out, args.design, dataclasses.replace(SE.SETTINGS, duration=args.duration))
    print((args.out / "sensitivity.md").read_text().split("## Comfort")[0])
    print(f"wall time {res['wall_time_s']:.1f} s; wrote {', '.join(res['written'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
