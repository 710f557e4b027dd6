"""Study: the non-isolated ambulance against the isolated compartment, passive and skyhook.

Step (0.05 m) and Watt hump (3.7 m x 0.1 m) at 20 km/h, nominal and Table 5 loads, 10 s at 1 kHz.
Writes under OUT (default ``results/``):

* ``passive_baseline.md`` — the table (a_w, VDV, MTVV, peak, comfort class, max stroke, max
  force, a_w reduction against the non-isolated ambulance) and the modal tables;
* ``passive_baseline.json`` and ``passive_baseline.csv`` — the same numbers;
* ``passive_baseline_<road>_<load>.png`` — displacement and acceleration against time for the
  three configurations (as the paper's Figs. 6, 7, 10, 11);
* ``transmissibility.png`` — road-to-pelvis transmissibility with the Wk curve.

Run: ``python studies/passive_baseline.py [--out DIR] [--duration S]``.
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

import jax  # noqa: E402

import ambujax as aj  # noqa: E402
from ambujax.analysis import reproduce  # noqa: E402
from ambujax import comfort, io
from ambujax import design as D
from ambujax.report import fmt
from ambujax.report import plots  # noqa: E402
from ambujax import model as M  # noqa: E402
from ambujax import modes as modal  # noqa: E402
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)

SPEED_KMH = 20.0
ROADS = {"step": aj.Step(height=0.05, start=1.0), "watt": aj.WattHump(start=1.0)}
LOADS = ("nominal", "table5")
CASES = (  # (label, config, controller)
    ("non-isolated", "nonisolated", aj.Passive()),
    ("isolated, passive", "isolated", aj.Passive()),
    ("isolated, skyhook", "isolated", aj.Skyhook(3000.0)),
)
COLUMNS = ("a_w", "vdv", "mtvv", "peak_acc", "max_stroke", "max_force", "max_speed")


def run(out: Path, duration: float = 10.0) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    t0 = time.perf_counter()
    # Every road and load of a configuration in one compiled, vmapped simulation.
    keys, roads, batch = reproduce.ride_batch(ROADS, LOADS)
    trajs = {}
    for label, config, controller in CASES:
        tr = jax.vmap(lambda road, p: aj.simulate(p, road, controller, config=config,
                                                  speed=SPEED_KMH / 3.6,
                                                  duration=duration))(roads, batch)
        outs = jax.vmap(D.ride_outputs)(tr, batch)
        for i, (road_name, load) in enumerate(keys):
            one = jax.tree_util.tree_map(lambda x: x[i], tr)
            trajs[(road_name, load, label)] = one
            o = {k: v[i] for k, v in outs.items()}
            m = {k: float(v) for k, v in o.items() if k != "status"}
            params = aj.load_case(load)
            limits = (D.ride_limits(o, params, random=False)
                      if config == "isolated" else None)  # no AVI units without isolation
            rows.append({"road": road_name, "load": load, "case": label, **m,
                         "comfort_class": comfort.comfort_class(m["a_w"]),
                         "limits": limits})
    rows.sort(key=lambda r: (list(ROADS).index(r["road"]), LOADS.index(r["load"])))
    for road_name in ROADS:
        for load in LOADS:
            _figure({label: trajs[(road_name, load, label)] for label, _, _ in CASES},
                    out / f"passive_baseline_{road_name}_{load}.png",
                    f"{road_name} at {SPEED_KMH:g} km/h, {load} load")
    for r in rows:
        base = next(b for b in rows if b["road"] == r["road"] and b["load"] == r["load"]
                    and b["case"] == "non-isolated")
        r["reduction_a_w_pct"] = 100.0 * (1.0 - r["a_w"] / base["a_w"])
        r["reduction_peak_pct"] = 100.0 * (1.0 - r["peak_acc"] / base["peak_acc"])
    wall = time.perf_counter() - t0

    mode_tables = {c: modal.modes(M.build_model(aj.Params(), c))
                   for c in ("nonisolated", "isolated")}
    plots.plot_transmissibility(aj.Params(), out / "transmissibility.png",
                                speed=SPEED_KMH / 3.6)
    result = {"speed_kmh": SPEED_KMH, "duration_s": duration, "rows": rows, "modes": mode_tables,
              "wall_time_s": wall}
    io.write_json(out / "passive_baseline.json", result)
    _write_table_csv(out / "passive_baseline.csv", rows)
    io.atomic_write_text(out / "passive_baseline.md", _markdown(result))
    return result


def _write_table_csv(path, rows):
    import csv
    import io as _io

    keys = ["road", "load", "case", *COLUMNS, "comfort_class", "reduction_a_w_pct"]
    buf = _io.StringIO()
    w = csv.DictWriter(buf, keys, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    io.atomic_write_text(path, buf.getvalue())


def _figure(trajs, path, title):
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for label, tr in trajs.items():
        t = np.asarray(tr.t)
        ax[0].plot(t, 1e3 * np.asarray(tr.patient_disp[:, 0]), label=label)
        ax[1].plot(t, np.asarray(tr.pelvis_acc), label=label)
    ax[0].set_ylabel("patient vertical displacement (mm)")
    ax[1].set_ylabel("patient vertical acceleration (m/s²)")
    ax[1].set_xlabel("time (s)")
    ax[0].set_title(title)
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    plots.save_figure(fig, path)


def _markdown(result) -> str:
    lines = [
        "# Passive baseline: non-isolated, isolated passive and skyhook",
        "",
        f"Step (0.05 m) and Watt hump (3.7 m x 0.1 m) at {result['speed_kmh']:g} km/h, "
        f"{result['duration_s']:g} s at 1 kHz. Patient pelvis at the nominal compartment CG "
        "(Wk), head 0.8 m forward (Wj). Reductions are of a_w against the non-isolated "
        "ambulance on the same road and load. Skyhook gain 3000 N s/m per AVI unit.",
        "",
        "| road | load | case | a_w (m/s²) | VDV (m/s^1.75) | MTVV (m/s²) | peak (m/s²) | "
        "comfort class | max stroke (mm) | max force (N) | a_w cut | limits |",
        "|---|---|---|---:|---:|---:|---:|---|---:|---:|---:|---|",
    ]
    for r in result["rows"]:
        lines.append(
            f"| {r['road']} | {r['load']} | {r['case']} | {fmt.number(r['a_w'])} | "
            f"{fmt.number(r['vdv'])} | {fmt.number(r['mtvv'])} | {fmt.number(r['peak_acc'])} | "
            f"{r['comfort_class']} | "
            + ("— | — | — | no AVI units |" if r["limits"] is None else
               f"{fmt.shown(r['max_stroke'], 'm')[0]} | {fmt.number(r['max_force'])} | "
               f"{r['reduction_a_w_pct']:.0f} % | {_limits_cell(r['limits'])} |"))
    lines += ["", f"Limits: every limit of the AVI units that applies to the ride (the r.m.s. "
              f"force counts on random roads only); a broken one is named with its "
              f"{fmt.MARGIN}. No end stop is modelled: a stroke beyond the limit is what the "
              "unit would need.", ""]
    for road in ROADS:
        for load in LOADS:
            lines += [f"![{road} at {result['speed_kmh']:g} km/h, {load} load: the patient's "
                      f"displacement and acceleration for the three configurations]"
                      f"(passive_baseline_{road}_{load}.png)", ""]
    for config, ms in result["modes"].items():
        lines += [f"## Modes, {config} model (nominal load)", "",
                  "| f_n (Hz) | ζ | dominant DOF | energy share |", "|---:|---:|---|---:|"]
        for d in ms:
            tag = " (overdamped pole)" if d["overdamped"] else ""
            lines.append(f"| {d['frequency_hz']:.3f} | {d['damping_ratio']:.3f} | "
                         f"{d['dominant_dof']}{tag} | {d['energy_share']:.0%} |")
        lines.append("")
    lines += ["![Road-to-pelvis transmissibility of the non-isolated and the isolated (passive) "
              "ambulance, with the Wk weighting](transmissibility.png)", ""]
    return "\n".join(lines)


def _limits_cell(limits: dict) -> str:
    """"held" or the broken limits with their margins."""
    over = [f"⚠ {v['label']} {fmt.margin_pct(v['margin'])}" for v in limits.values()
            if v["applies"] and not v["margin"] >= 0]
    return "; ".join(over) if over else "held"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args(argv)
    res = run(args.out, args.duration)
    print((args.out / "passive_baseline.md").read_text())
    print(f"passive baseline: {len(res['rows'])} simulations in {res['wall_time_s']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
