"""Study: the optimized design's neighbourhood — a_w and the limits over the air spring's volume
V0 and damping C_a, the controller kept.

A grid sweep (`ambujax.analysis.sweep`) of a design file (default: the main job's
``OUT/optimize/design.toml``): V0 and C_a each from a third to three times the design's value
(log-spaced, the design's own value among them), the controller's settings those of the design
(re-designed on each point's vehicle as the optimizer does), on the Watt hump at 20 km/h with
the nominal load. Writes under OUT: ``design_map.nc`` / ``.csv`` (every point: a_w, VDV, peaks
and every margin), ``design_map_a_w.png`` (a_w with each limit's boundary drawn and the side
where a limit breaks hatched; the design starred) and ``design_map.md``.

Run: ``python studies/design_map.py [--out DIR] [--design FILE] [--num N]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ambujax import design as D
from ambujax import io
from ambujax import use_float64
from ambujax.analysis import sweep as SW
from ambujax.report import fmt, plots

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)

SPEED_KMH = 20.0
SPAN = 3.0
"""Each axis runs from the design's value / SPAN to its value x SPAN (-)."""
DURATION = 6.0
"""Seconds per ride (s): the hump's transient has decayed by then."""
LIMITS = ("margin_force", "margin_stroke", "margin_speed")
"""The limits drawn (the r.m.s. force applies on random roads only)."""


def run(out: Path, design: Path | None = None, num: int = 5) -> dict:
    out = Path(out)
    design = out / "optimize" / "design.toml" if design is None else Path(design)
    t0 = time.perf_counter()
    controller, values = D.read_design(design)
    v0 = float(np.asarray(values["air_spring.volume"]))
    ca = float(np.asarray(values["air_spring.damping"]))
    axes = {"air_spring.volume": np.unique(np.r_[np.geomspace(v0 / SPAN, v0 * SPAN, num), v0]),
            "air_spring.damping": np.unique(np.r_[np.geomspace(ca / SPAN, ca * SPAN, num), ca])}
    case = SW.Case(road="watt", speed=SPEED_KMH / 3.6, controller=controller, design=design,
                   duration=DURATION, dt=1e-3)
    ds = SW.sweep(case, axes, progress=True)
    written = [str(p) for p in SW.save(ds, out, "design_map").values()]
    fig = SW.plot_heatmap(ds, "a_w", "air_spring.damping", "air_spring.volume", margins=LIMITS,
                          title=f"a_w around the optimized design ({controller}), Watt hump "
                                f"at {SPEED_KMH:g} km/h")
    ax = fig.axes[0]
    ax.plot([ca], [v0], marker="*", ms=15, color="gold", mec="k", ls="",
            label="optimized design")
    ax.legend(handles=ax.get_legend().legend_handles + [ax.lines[-1]], fontsize=8,
              loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    written.append(str(plots.save_figure(fig, out / "design_map_a_w.png")))
    ok = (ds["status"].values == 0)
    for m in LIMITS:
        ok &= ds[m].values >= 0
    here = ds.sel({"air_spring.volume": v0, "air_spring.damping": ca})
    wall = time.perf_counter() - t0
    lines = [
        "# The optimized design's neighbourhood: air-spring volume and damping", "",
        f"The design of `{design.name}` ({controller}) with its air spring's volume V0 and "
        f"damping C_a each varied from a third to three times its value "
        f"({ds.sizes['air_spring.volume']} x {ds.sizes['air_spring.damping']} points), the "
        f"controller's settings kept, on the "
        f"Watt hump at {SPEED_KMH:g} km/h, {DURATION:g} s rides. At the design: a_w "
        f"{fmt.quantity(float(here['a_w']), 'm/s²')}, stroke "
        f"{fmt.margin_pct(float(here['margin_stroke']))} "
        f"and peak force {fmt.margin_pct(float(here['margin_force']))} ({fmt.MARGIN}). "
        f"{int(ok.sum())} of {ok.size} points keep every limit on this ride.", "",
        "![a_w over the air spring's volume and damping around the optimized design; each "
        "limit's boundary drawn, the side where a limit breaks hatched](design_map_a_w.png)", "",
        f"Sweep wall time {wall:.1f} s (compilation included).", ""]
    io.atomic_write_text(out / "design_map.md", "\n".join(lines))
    return {"wall_time_s": wall, "points": int(ok.size), "feasible": int(ok.sum()),
            "written": written}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--design", type=Path, default=None)
    ap.add_argument("--num", type=int, default=5)
    args = ap.parse_args(argv)
    res = run(args.out, args.design, args.num)
    print((args.out / "design_map.md").read_text())
    print(f"wall time {res['wall_time_s']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
