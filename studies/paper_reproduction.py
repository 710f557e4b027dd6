"""Study: reproduce the paper's control results (pole placement, LQR, MRAC), then say how ours
differ. Step and Watt hump at 20 km/h, nominal and Table 5 loads; plus the Table 5 specialist
joining during the ride (MRAC tracking its reference model, as the paper's Figs. 14–15).

Writes under OUT (default ``results/``): ``paper_reproduction.md`` (tables beside the paper's
claims), ``paper_reproduction.json`` (per scenario and controller: metrics, reductions, limits),
``paper_reproduction_<road>_<load>.png`` (patient acceleration per controller),
``mrac_tracking_<road>.png`` and ``mrac_load_change.png`` (tracking and tracking error).

Run: ``python studies/paper_reproduction.py [--out DIR] [--duration S]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ambujax import io, plots  # noqa: E402
from ambujax import reproduce as R  # noqa: E402


def run(out: Path, duration: float = 10.0) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    result = R.run(duration)
    io.write_json(out / "paper_reproduction.json", R.summary(result))
    io.atomic_write_text(out / "paper_reproduction.md", R.markdown(result) + _figure_list())
    trajs = result["trajectories"]
    for road in R.ROADS:
        for load in R.LOADS:
            fig, ax = plt.subplots(figsize=(8, 4))
            for (rd, ld, label), tr in trajs.items():
                if rd == road and ld == load:
                    ax.plot(np.asarray(tr.t), np.asarray(tr.pelvis_acc), label=label, lw=1)
            ax.set_xlabel("time (s)")
            ax.set_ylabel("patient vertical acceleration (m/s²)")
            ax.set_title(f"{road} at {R.SPEED_KMH:g} km/h, {load} load")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            plots._save(fig, out / f"paper_reproduction_{road}_{load}.png")
        _tracking(trajs[(road, "table5", "MRAC, λ = 0.5 Hz")], out / f"mrac_tracking_{road}.png",
                  f"MRAC tracking its reference model, {road}, Table 5 load (unknown to it)")
    lc = result["load_change"]
    _tracking(lc["MRAC adapting"]["traj"], out / "mrac_load_change.png",
              f"MRAC, specialist joins at t = {0.2 * duration:g} s "
              f"(Watt hump at {0.36 * duration:g} s)",
              compare=lc["MRAC, Γ = 0"]["traj"])
    return result


def _tracking(tr, path, title, compare=None):
    st = tr.controller_state
    t = np.asarray(tr.t)
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    ax[0].plot(t, 1e3 * np.asarray(st.x[:, 0]), label="compartment heave rel. body (measured)")
    ax[0].plot(t, 1e3 * np.asarray(st.x_ref[:, 0]), "--", label="reference model")
    ax[0].set_ylabel("relative heave (mm)")
    ax[1].plot(t, 1e3 * np.asarray(st.error[:, 0]), label="tracking error")
    if compare is not None:
        ax[1].plot(t, 1e3 * np.asarray(compare.controller_state.error[:, 0]), alpha=0.7,
                   label="tracking error, same MRAC with Γ = 0")
    ax[1].set_ylabel("heave error (mm)")
    ax[2].plot(t, np.asarray(st.x[:, 3]), label="compartment heave velocity (measured)")
    ax[2].plot(t, np.asarray(st.x_ref[:, 3]), "--", label="reference model")
    ax[2].plot(t, np.gradient(np.asarray(tr.body_disp), t), alpha=0.5, label="body heave velocity")
    ax[2].set_ylabel("velocity (m/s)")
    ax[3].plot(t, np.asarray(st.error[:, 3]), label="velocity tracking error")
    ax[3].set_ylabel("velocity error (m/s)")
    ax[3].set_xlabel("time (s)")
    ax[0].set_title(title)
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="upper right")
    plots._save(fig, path)


def _figure_list():
    return ("\nFigures: `paper_reproduction_<road>_<load>.png` (patient acceleration per "
            "controller), `mrac_tracking_<road>.png` (the paper's Figs. 14–15), "
            "`mrac_load_change.png`.\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args(argv)
    run(args.out, args.duration)
    print((args.out / "paper_reproduction.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
