"""Study: how a ride enters a random road. The non-isolated ambulance on ISO 8608 roads, judged
where a start transient would show:

* ``iso8608:C:14`` at 80 km/h, 8 s: a_w and the peak pelvis acceleration, beside the same
  stationary road faded in by hand (its grid times a half-cosine over 20 m, written out here
  with numpy, independently of `ambujax.road.run_in_window`);
* 80 rides of 4 s (classes A–E, seeds 0–3, 30/60/90/110 km/h): the largest pelvis acceleration
  in the first 0.5 s against that over the rest of the ride;
* class D at 50 km/h, 8 s, seeds 0–19: the largest left–right height difference under either
  axle, with the default track coherence and with independent tracks.

Run: ``python studies/road_entry.py [--out FILE.json]`` (about two minutes on two cores); with
``PYTHONPATH=<other tree>`` it measures another version of ambujax (the script keeps to the
calls every version since the ISO 8608 road has).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

import ambujax as aj
from ambujax import io
from ambujax import road as R
from ambujax import simulation as S

HAND_RUN_IN = 20.0  # m, the fade of the by-hand reference


def _ride(params, road, kmh: float, duration: float):
    tr = S.simulate(params, road, config="nonisolated", speed=kmh / 3.6, duration=duration)
    acc = np.abs(np.asarray(tr.pelvis_acc))
    n0 = int(round(0.5 / float(tr.dt)))
    return float(S.ride_metrics(tr)["a_w"]), float(acc[:n0].max()), float(acc[n0:].max())


def _faded_by_hand(road) -> R.SampledProfile:
    x, z = (np.asarray(a) for a in road.grid())
    w = 0.5 - 0.5 * np.cos(np.pi * np.clip(x / HAND_RUN_IN, 0.0, 1.0))
    return R.SampledProfile(x, z * w[:, None])


def measure() -> dict:
    params = aj.Params()
    road = R.parse_road("iso8608:C:14")
    a_w, first, rest = _ride(params, road, 80.0, 8.0)
    a_w_hand, _, _ = _ride(params, _faded_by_hand(road), 80.0, 8.0)
    out = {"C14_at_80": {"a_w": a_w, "peak_acc": max(first, rest), "a_w_faded_by_hand": a_w_hand,
                         "ratio_to_faded_by_hand": a_w / a_w_hand}}
    rides = []
    for cls in "ABCDE":
        for seed in range(4):
            for kmh in (30.0, 60.0, 90.0, 110.0):
                _, first, rest = _ride(params, R.parse_road(f"iso8608:{cls}:{seed}"), kmh, 4.0)
                rides.append({"road": f"iso8608:{cls}:{seed}", "speed_kmh": kmh,
                              "first_0_5_s": first, "rest": rest, "ratio": first / rest})
    worst = max(rides, key=lambda r: r["ratio"])
    out["first_half_second"] = {"rides": len(rides),
                                "rides_first_above_rest": sum(r["ratio"] > 1 for r in rides),
                                "worst": worst}
    t = np.arange(0.0, 8.0, 1e-3)
    wheelbase = float(params.geometry.wheelbase)
    lr = {}
    for label, kw in (("default", {}), ("independent", {"coherence": "independent"})):
        diffs = []
        for seed in range(20):
            w = np.asarray(R.wheel_inputs(R.parse_road(f"iso8608:D:{seed}", **kw), 50 / 3.6,
                                          wheelbase, t))
            diffs.append(float(max(np.abs(w[:, 0] - w[:, 1]).max(),
                                   np.abs(w[:, 2] - w[:, 3]).max())))
        lr[label] = {"max_m": max(diffs), "median_m": float(np.median(diffs))}
    out["left_right_D_at_50"] = lr
    z0 = R.wheel_inputs(R.parse_road("iso8608:C:0"), 60 / 3.6, wheelbase, np.zeros(1))
    out["heights_at_t0_C0_m"] = np.asarray(z0)[0].tolist()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="JSON file to write")
    args = ap.parse_args(argv)
    aj.use_float64()
    out = measure()
    print(json.dumps(out, indent=1))
    if args.out is not None:
        io.write_json(args.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
