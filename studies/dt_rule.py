"""Study: how far the comfort metrics move with the sample interval — the evidence for the dt rule.

Each case (non-isolated passive, isolated passive, skyhook 3000 N s/m, and optionally the MRAC of
`MRAC.from_params`) rides the step and the Watt hump at 20 km/h and ISO 8608 class C at 60 km/h
for 5 s at every sample interval of `DTS`; a_w and VDV are compared with dt = 0.1 ms. The dt rule
of `ambujax.validation` (ten samples per period of the model's fastest mode, 6.65 ms for the
paper's vehicle) is marked in the table. Intervals past the rule are run with
``allow_coarse_dt=True``.

Writes ``dt_rule.md`` and ``dt_rule.json`` under OUT (default ``results/``).

Run: ``python studies/dt_rule.py [--out DIR] [--mrac]`` (a few minutes; every dt compiles anew).
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import jax

import ambujax as aj
from ambujax import io, validation
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)

DTS = (1e-4, 1e-3, 2e-3, 4e-3, 7e-3, 1e-2, 2e-2, 5e-2)
ROADS = {"step": (aj.Step(), 20 / 3.6), "watt": (aj.WattHump(), 20 / 3.6),
         "iso8608:C": (aj.ISO8608(road_class="C"), 60 / 3.6)}


def run(mrac: bool = False) -> dict:
    params = aj.Params()
    cases = {"non-isolated, passive": ("nonisolated", aj.Passive()),
             "isolated, passive": ("isolated", aj.Passive()),
             "skyhook 3000 N s/m": ("isolated", aj.Skyhook(3000.0))}
    if mrac:
        cases["MRAC (from_params)"] = ("isolated", aj.MRAC.from_params(params))
    out = {"dt_limit_s": validation.max_dt(params, "isolated"), "cases": {}}
    for label, (config, controller) in cases.items():
        for road, (profile, speed) in ROADS.items():
            row = {}
            for dt in DTS:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", validation.CoarseSampleWarning)
                    traj = aj.simulate(params, profile, controller, config=config, speed=speed,
                                       duration=5.0, dt=dt, allow_coarse_dt=True)
                m = aj.ride_metrics(traj)
                row[dt] = (float(m["a_w"]), float(m["vdv"]))
                jax.clear_caches()  # one program per dt: keep the process's mappings few
            ref = row[DTS[0]]
            out["cases"][f"{label} / {road}"] = {
                f"{dt:g}": {"a_w_error_pct": 100 * (a / ref[0] - 1),
                            "vdv_error_pct": 100 * (v / ref[1] - 1)} for dt, (a, v) in row.items()}
            print(label, road, flush=True)
    return out


def markdown(result: dict) -> str:
    limit = result["dt_limit_s"]
    head = " | ".join(f"{1e3 * dt:g} ms{' (past the rule)' if dt > limit else ''}"
                      for dt in DTS[1:])
    lines = [f"# Sample interval against the comfort metrics (dt rule: dt ≤ {1e3 * limit:.2f} ms)",
             "", "Error of a_w / VDV against dt = 0.1 ms, 5 s rides.", "",
             f"| case | {head} |", "|---|" + "---:|" * (len(DTS) - 1)]
    for name, row in result["cases"].items():
        cells = " | ".join(f"{row[f'{dt:g}']['a_w_error_pct']:+.2f} / "
                           f"{row[f'{dt:g}']['vdv_error_pct']:+.2f} %" for dt in DTS[1:])
        lines.append(f"| {name} | {cells} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--mrac", action="store_true", help="add the MRAC of MRAC.from_params")
    args = ap.parse_args(argv)
    result = run(args.mrac)
    io.write_json(args.out / "dt_rule.json", result)
    io.atomic_write_text(args.out / "dt_rule.md", markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
