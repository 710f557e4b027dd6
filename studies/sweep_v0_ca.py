"""Study: the paper's MRAC over the air-spring volume V0 x the AVI damping C_a, and over the speed
x an added mass, on the Watt hump.

Two grid sweeps (`ambujax.analysis.sweep`), nominal load, the paper's MRAC (the initial design of
`ambujax.design.design_space`, re-designed for each V0 and C_a as the optimizer does):

1. V0 (2–30 L, log, plus the paper's 7.25 L) x C_a (1–5000 N s/m, log, plus the paper's
   10 N s/m) at 20 km/h: a_w and the constraint margins (peak commanded force, stroke, motor
   speed, r.m.s. force);
2. speed (10–45 km/h) x a mass added at the compartment's CG (0–280 kg, unknown to the MRAC),
   paper hardware.

Writes under OUT (default ``results/``): ``sweep_v0_ca.nc`` / ``.csv`` and
``sweep_speed_mass.nc`` / ``.csv`` (NetCDF 3 and one CSV row per point),
``sweep_v0_ca_a_w.png`` (a_w with the limits drawn where each margin crosses zero),
``sweep_v0_ca_margins.png`` (the four margins), ``sweep_speed_mass_a_w.png`` and the summary
``sweep_v0_ca.md``.

The default (8 x 8 grids, 6 s rides at 1 kHz) runs in well under a minute on a 2-core CPU;
``--full`` uses a 16 x 16 and a 15 x 15 grid and 10 s rides.

Run: ``python studies/sweep_v0_ca.py [--out DIR] [--full]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ambujax import io
from ambujax.report import plots  # noqa: E402
from ambujax import params as P  # noqa: E402
from ambujax.analysis import sweep as SW  # noqa: E402
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)

SPEED_KMH = 20.0
HARD = ("margin_force", "margin_stroke", "margin_speed")
"""The limits that apply on a deterministic road (the r.m.s. force is a thermal limit, which the
optimizer applies on random roads only; it is shown but not required here)."""


def _with_value(grid, value):
    return np.unique(np.concatenate([grid, [value]]))


def _grids(full: bool):
    n = 15 if full else 7
    paper = P.Params().air_spring
    v0 = _with_value(np.geomspace(0.002, 0.030, n), float(paper.volume))
    ca = _with_value(np.geomspace(1.0, 5000.0, n), float(paper.damping))
    m = 15 if full else 8
    speed_kmh = np.linspace(10.0, 45.0, m)
    added = np.linspace(0.0, 280.0, m)
    return v0, ca, speed_kmh, added


def _feasible(ds, margins=HARD):
    ok = ds["status"].values == 0
    for m in margins:
        ok &= ds[m].values >= 0
    return ok


def _table(ds, var, row, col, fmt, row_scale=1.0, col_scale=1.0, row_unit="", col_unit="",
           mark=None):
    cols = ds[col].values
    head = [f"{row} ({row_unit}) \\ {col} ({col_unit})"] + [f"{c * col_scale:.3g}" for c in cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    z = ds[var].transpose(row, col).values
    marks = None if mark is None else mark.transpose(row, col).values
    for i, r in enumerate(ds[row].values):
        cells = []
        for j in range(len(cols)):
            s = format(z[i, j], fmt)
            if marks is not None and not marks[i, j]:
                s += " ✗"
            cells.append(s)
        lines.append(f"| {r * row_scale:.3g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _violations(ds) -> str:
    ok = ds["status"].values == 0
    parts = [f"{SW.MARGINS[m][2]} {int(np.sum(ok & (ds[m].values < 0)))}" for m in HARD]
    return f"points violating each limit (of {ok.size}): " + ", ".join(parts)


def run(out, full: bool = False, progress: bool = True) -> dict:
    """Run both sweeps and write their files into `out`; returns a summary dict."""
    out = Path(out)
    t0 = time.perf_counter()
    v0, ca, speed_kmh, added = _grids(full)
    duration = 10.0 if full else 6.0
    case = SW.Case(road="watt", speed=SPEED_KMH / 3.6, controller="mrac", duration=duration,
                   dt=1e-3)
    hw = SW.sweep(case, {"air_spring.volume": v0, "air_spring.damping": ca}, progress=progress)
    sm = SW.sweep(case, {"speed": speed_kmh / 3.6, "added_mass": added}, progress=progress)
    written = []
    for ds, stem in ((hw, "sweep_v0_ca"), (sm, "sweep_speed_mass")):
        written += [str(p) for p in SW.save(ds, out, stem).values()]

    paper = P.Params().air_spring
    fig = SW.plot_heatmap(hw, "a_w", "air_spring.damping", "air_spring.volume", margins=HARD)
    ax = fig.axes[0]
    ax.plot([float(paper.damping)], [float(paper.volume)], marker="*", ms=16, color="gold",
            mec="k", ls="", label="paper design")
    ax.legend(fontsize=8, loc="best", framealpha=0.85,
              handles=ax.get_legend().legend_handles + [ax.lines[-1]])
    written.append(str(plots.save_figure(fig, out / "sweep_v0_ca_a_w.png")))

    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    for a, m in zip(axes.ravel(), SW.MARGINS):
        SW.plot_heatmap(hw, m, "air_spring.damping", "air_spring.volume", margins=[m], ax=a,
                        cmap="RdYlGn", title=SW.MARGINS[m][1])
    fig.tight_layout()
    written.append(str(plots.save_figure(fig, out / "sweep_v0_ca_margins.png")))

    fig = SW.plot_heatmap(sm, "a_w", "speed", "added_mass", margins=HARD,
                          title=f"paper MRAC and hardware, Watt hump, {duration:g} s")
    written.append(str(plots.save_figure(fig, out / "sweep_speed_mass_a_w.png")))

    # Summary.
    i_v = int(np.argmin(np.abs(v0 - float(paper.volume))))
    i_c = int(np.argmin(np.abs(ca - float(paper.damping))))
    at_paper = hw.isel({"air_spring.volume": i_v, "air_spring.damping": i_c})
    ok = _feasible(hw)
    a_w = np.where(ok, hw["a_w"].values, np.inf)
    best = None
    if np.isfinite(a_w).any():
        bi, bj = np.unravel_index(np.argmin(a_w), a_w.shape)
        best = hw.isel({"air_spring.volume": int(bi), "air_spring.damping": int(bj)})
    low = np.unravel_index(np.nanargmin(np.where(hw["status"].values == 0, hw["a_w"].values,
                                                 np.nan)), a_w.shape)
    lowest = hw.isel({"air_spring.volume": int(low[0]), "air_spring.damping": int(low[1])})
    wall = time.perf_counter() - t0

    def point(p):
        return (f"V0 = {1e3 * float(p['air_spring.volume']):.2f} L, C_a = "
                f"{float(p['air_spring.damping']):.3g} N s/m: a_w = {float(p['a_w']):.3f} m/s², "
                f"max command {float(p['max_force_cmd']):.0f} N, stroke "
                f"{1e3 * float(p['max_stroke']):.1f} mm, speed {float(p['max_speed']):.2f} m/s "
                f"(margins force {100 * float(p['margin_force']):+.0f} %, stroke "
                f"{100 * float(p['margin_stroke']):+.0f} %, speed "
                f"{100 * float(p['margin_speed']):+.0f} %)")

    hw_ok = _feasible(hw)
    sm_ok = _feasible(sm)
    md = [
        "# Sweeps: V0 x C_a, and speed x added mass (Watt hump, paper MRAC)", "",
        f"Watt hump (3.7 m x 0.1 m) at {SPEED_KMH:g} km/h, nominal load, {duration:g} s at 1 kHz, "
        "the paper's MRAC re-designed for each hardware point. Grids "
        f"{len(v0)} x {len(ca)} and {len(speed_kmh)} x {len(added)}; "
        f"{hw.attrs['n_failed'] + sm.attrs['n_failed']} failed simulations; wall time "
        f"{wall:.1f} s (including compilation).", "",
        "A margin is 1 − value / limit (≥ 0: the limit holds): peak *commanded* force / 1488 N, "
        "stroke / 75 mm, motor speed / 3.5 m/s; the r.m.s. force (thermal, 232.1 N) is drawn "
        "in `sweep_v0_ca_margins.png` but, as in the optimizer, not required on a hump.", "",
        "## V0 x C_a at 20 km/h", "",
        f"- Paper design (grid point): {point(at_paper)}.",
        f"- Lowest a_w on the grid: {point(lowest)}.",
        (f"- Lowest a_w meeting the force, stroke and speed limits: {point(best)}."
         if best is not None else
         "- No grid point meets the force, stroke and speed limits together."),
        f"- Grid points meeting those limits: {int(hw_ok.sum())} of {hw_ok.size}; "
        f"{_violations(hw)}.", "",
        "a_w (m/s²); ✗ marks a point that violates a limit:", "",
        _table(hw, "a_w", "air_spring.volume", "air_spring.damping", ".3f", row_scale=1e3,
               row_unit="L", col_unit="N s/m", mark=hw["margin_force"].copy(data=hw_ok)), "",
        "Stroke margin (%):", "",
        _table((hw.assign(m100=100 * hw["margin_stroke"])), "m100", "air_spring.volume",
               "air_spring.damping", ".0f", row_scale=1e3, row_unit="L", col_unit="N s/m"), "",
        "![a_w over V0 and C_a](sweep_v0_ca_a_w.png)", "",
        "![margins over V0 and C_a](sweep_v0_ca_margins.png)", "",
        "## Speed x added mass (paper hardware)", "",
        f"A mass at the compartment's CG that the MRAC does not know. Points meeting the force, "
        f"stroke and speed limits: {int(sm_ok.sum())} of {sm_ok.size}; {_violations(sm)}.", "",
        "a_w (m/s²); ✗ marks a point that violates a limit:", "",
        _table(sm, "a_w", "added_mass", "speed", ".3f", col_scale=3.6, row_unit="kg",
               col_unit="km/h", mark=sm["margin_force"].copy(data=sm_ok)), "",
        "![a_w over speed and added mass](sweep_speed_mass_a_w.png)", "",
        "Data: `sweep_v0_ca.nc`, `sweep_v0_ca.csv`, `sweep_speed_mass.nc`, "
        "`sweep_speed_mass.csv` (NetCDF 3 with units; one CSV row per point).", "",
    ]
    written.append(str(io.atomic_write_text(out / "sweep_v0_ca.md", "\n".join(md))))
    return {"wall_time_s": wall, "written": written, "feasible_v0_ca": int(hw_ok.sum()),
            "feasible_speed_mass": int(sm_ok.sum())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--full", action="store_true", help="16 x 16 and 15 x 15 grids, 10 s rides")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    res = run(args.out, full=args.full, progress=not args.no_progress)
    print((args.out / "sweep_v0_ca.md").read_text())
    print(f"wall time {res['wall_time_s']:.1f} s; wrote {', '.join(res['written'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
