"""Reproduce the source paper's control study, and say plainly where it differs.

Step (0.05 m) and Watt hump at 20 km/h, nominal and Table 5 loads: the non-isolated ambulance
against the isolated compartment under pole placement, LQR and MRAC. Every controller is
designed on the *nominal* parameters; the Table 5 load is unknown to it. The two loads of a
scenario run in one vmapped call. A third scenario has the specialist join during the ride
(MRAC adapting vs the same MRAC with Γ = 0) to show the tracking error going to zero.

Used by ``ambujax reproduce`` and ``studies/paper_reproduction.py``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import comfort
from .. import controllers as _controllers
from .. import params as P
from ..design import CONSTRAINTS, ride_outputs
from ..report import fmt
from ..road import Composite, Step, WattHump
from ..simulation import LoadChange, ride_metrics, simulate, status_message

SPEED_KMH = 20.0
WINDOW = 5.0
"""Seconds of each ride the figures show (the transients of the step and the hump are over)."""
ROADS = {"step": Step(height=0.05, start=1.0), "watt": WattHump(start=1.0)}
LOADS = ("nominal", "table5")

#: What the paper reports (model.md §7): reductions of the vertical acceleration at the patient.
PAPER_CLAIMS = {
    "step": {"reduction_pct": 90.0, "comfort_class": "a little uncomfortable",
             "passive_peak": "12.5 / −3.5 m/s²"},
    "watt": {"reduction_pct": 96.0, "comfort_class": "not uncomfortable",
             "passive_peak": "0.4 / −2.8 m/s²"},
    "overall": {"reduction_pct": 80.0},
}


def controllers(nominal: P.Params):
    """label -> (config, controller), all designed on `nominal`."""
    get = _controllers.get
    return {
        "non-isolated": ("nonisolated", get("passive").make(nominal)),
        "pole placement": ("isolated", get("pole").make(nominal)),
        "LQR": ("isolated", get("lqr").make(nominal)),
        "MRAC, λ = 0.5 Hz": ("isolated", get("mrac").make(nominal)),
        "MRAC, λ = 3 Hz, ζ = 0.7": ("isolated", get("mrac").make(
            nominal, {"lam": 2 * math.pi * 3.0, "zeta": 0.7})),
    }


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def _index(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def ride_batch(roads=None, loads=LOADS):
    """The study's rides as one batch: ``(keys, roads, params)`` with ``keys`` the (road name,
    load) of each ride, ``roads`` one `Composite` of a step and a Watt hump per ride (the one
    absent at zero height, which adds exactly 0 to the profile) and ``params`` the rides'
    vehicles, stacked — so that every road and load of a controller runs in one compiled,
    vmapped simulation."""
    roads = ROADS if roads is None else roads
    step, hump = roads["step"], roads["watt"]
    keys, comps = [], []
    for name in roads:
        for load in loads:
            keys.append((name, load))
            comps.append(Composite((
                eqx.tree_at(lambda r: r.height, step, step.height * (name == "step")),
                eqx.tree_at(lambda r: r.height, hump, hump.height * (name == "watt")))))
    return keys, _stack(comps), _stack([P.load_case(load) for _, load in keys])


def _rides(roads, batch, controller, config, speed, duration):
    """The trajectories and `ride_outputs` of the batch (`ride_batch`) under `controller`."""
    trajs = jax.vmap(lambda road, p: simulate(p, road, controller, config=config, speed=speed,
                                              duration=duration))(roads, batch)
    return trajs, jax.block_until_ready(jax.vmap(ride_outputs)(trajs, batch))


def run(duration: float = 10.0, progress: Callable | None = None) -> dict:
    """Run the study; returns plain-Python rows and the trajectories needed for figures.

    `progress`, if given, is called with a line of text after each road and controller (both
    loads in one call) and each ride of the load-change scenario: what ran, in how many
    seconds, out of how many."""
    nominal = P.Params()
    ctrls = controllers(nominal)
    total = len(ctrls) + 2  # + the load change's two rides
    done = []
    say = progress or (lambda message: None)

    def tick(what, t0):
        done.append(what)
        say(f"{len(done)}/{total} {what} ({time.perf_counter() - t0:.3g} s)")

    keys, roads, batch = ride_batch()
    speed = SPEED_KMH / 3.6
    rows, trajectories = [], {}
    # The limits of the paper's study: the peaks (the r.m.s. force is a random-road limit).
    peaks = {c.name: c.margin for c in CONSTRAINTS if not c.random_only}
    for label, (config, ctrl) in ctrls.items():
        t0 = time.perf_counter()
        trajs, metrics = _rides(roads, batch, ctrl, config, speed, duration)
        tick(f"{label}, both roads and loads", t0)
        for i, (road_name, load) in enumerate(keys):
            m = {k: float(v[i]) for k, v in metrics.items() if k != "status"}
            rows.append({
                "road": road_name, "load": load, "controller": label, **m,
                "comfort_class": comfort.comfort_class(m["a_w"]),
                "status": status_message(metrics["status"][i]),
                # A limit holds where its margin (ambujax.design.ride_outputs) is >= 0;
                # the force limit is on the commanded force, as the optimizer's.
                "stroke_ok": m[peaks["stroke"]] >= 0.0,
                "force_ok": m[peaks["peak_force"]] >= 0.0,
                "speed_ok": m[peaks["motor_speed"]] >= 0.0,
            })
            trajectories[(road_name, load, label)] = _index(trajs, i)
    rows.sort(key=lambda r: (list(ROADS).index(r["road"]), LOADS.index(r["load"])))
    for r in rows:
        base = next(b for b in rows if b["road"] == r["road"] and b["load"] == r["load"]
                    and b["controller"] == "non-isolated")
        r["reduction_a_w_pct"] = 100.0 * (1.0 - r["a_w"] / base["a_w"])
        r["reduction_peak_pct"] = 100.0 * (1.0 - r["peak_acc"] / base["peak_acc"])
        r["limits_ok"] = bool(r["stroke_ok"] and r["force_ok"] and r["speed_ok"]
                              and r["status"] == "ok")
    return {"speed_kmh": SPEED_KMH, "duration_s": duration, "rows": rows,
            "trajectories": trajectories,
            "load_change": _load_change_run(nominal, duration, tick)}


def _load_change_run(nominal, duration, tick=None):
    """The Table 5 specialist joins at t = 0.2 T, before a Watt hump reached at 0.36 T (T the
    duration: t = 2 s and 3.6 s for the default 10 s). `tick(what, t0)` is told of each ride
    done."""
    change = LoadChange.table5(0.2 * duration)
    road = WattHump(start=0.36 * duration * SPEED_KMH / 3.6)
    out = {}
    mrac = _controllers.get("mrac")
    for label, gamma in (("MRAC adapting", None), ("MRAC, Γ = 0", 0.0)):
        t0 = time.perf_counter()
        off = {} if gamma is None else {g: gamma for g in ("gamma_x", "gamma_r", "gamma_theta")}
        ctrl = mrac.make(nominal, off)
        tr = simulate(nominal, road, ctrl, speed=SPEED_KMH / 3.6, duration=duration,
                      load_change=change)
        e = tr.controller_state.error
        out[label] = {
            "traj": tr,
            "final_heave_error_m": float(jnp.max(jnp.abs(e[-1000:, 0]))),
            "peak_heave_error_m": float(jnp.max(jnp.abs(e[:, 0]))),
            "final_stroke_m": float(jnp.max(jnp.abs(tr.stroke[-1000:]))),
            **{k: float(v) for k, v in ride_metrics(tr).items()},
        }
        if tick is not None:
            tick(f"load change, {label}", t0)
    return out


def summary(result) -> dict:
    """JSON-ready summary: for each scenario and controller the metrics, reductions, limits."""
    keep = ("a_w", "vdv", "mtvv", "peak_acc", "max_stroke", "max_force", "max_speed",
            "rms_force", "comfort_class", "reduction_a_w_pct", "reduction_peak_pct",
            "limits_ok", "stroke_ok", "force_ok", "speed_ok", "status")
    scenarios = {}
    for r in result["rows"]:
        key = f"{r['road']}/{r['load']}"
        scenarios.setdefault(key, {})[r["controller"]] = {k: r[k] for k in keep}
    lc = {k: {kk: vv for kk, vv in v.items() if kk != "traj"}
          for k, v in result["load_change"].items()}
    return {"speed_kmh": result["speed_kmh"], "duration_s": result["duration_s"],
            "scenarios": scenarios, "load_change_2s": lc, "paper_claims": PAPER_CLAIMS}


def _differences(rows) -> str:
    def get(road, ctrl, key):
        return min(r[key] if key != "max_stroke" else -r[key] for r in rows
                   if r["road"] == road and r["controller"] == ctrl)

    soft = "MRAC, λ = 0.5 Hz"
    return (
        "**Where and why we differ.** A per-axis skyhook reference model (MRAC at λ = 0.5 Hz, "
        "ζ = 1: the paper's Kp = λ², Kd = 2λ) comes close to the paper's reductions — "
        f"{get('step', soft, 'reduction_a_w_pct'):.0f} % on the step and "
        f"{get('watt', soft, 'reduction_a_w_pct'):.0f} % on the Watt hump — but only by letting "
        "the compartment stay still while the body moves under it: the AVI stroke reaches "
        f"{-1e3 * get('watt', soft, 'max_stroke'):.0f} mm on the hump, about twice the ±75 mm "
        "the units have (the paper's 150 mm is the full travel; it reports no stroke check). "
        "Held inside the stroke limit, the same structure (λ = 3 Hz, ζ = 0.7) and our "
        "pole-placement and LQR designs keep much less of the reduction. Reaching ≥ 90 % inside "
        "every limit needs what the design optimizer adds: feedforward of the measured mount "
        "motion, coupled across axes, and a softer air spring that frees motor force.")


def _unit(c) -> str:
    """The SI unit of constraint `c`'s limit."""
    return P.field_info(c.limit)["unit"]


def markdown(result) -> str:
    rows = result["rows"]
    lines = [
        "# Paper reproduction: pole placement, LQR and MRAC against the non-isolated ambulance",
        "",
        f"Step (0.05 m) and Watt hump (3.7 m x 0.1 m) at {result['speed_kmh']:g} km/h, "
        f"{result['duration_s']:g} s at 1 kHz. Every controller is designed on the nominal load; "
        "the Table 5 load (78 kg specialist, CG 39.75 mm forward and 23.9 mm right) is unknown "
        "to it. Reductions are against the non-isolated ambulance on the same road and load. "
        "Limits: " + ", ".join(
            f"{c.label} {fmt.quantity(float(P.get_path(P.Params(), c.limit)), _unit(c))}"
            for c in CONSTRAINTS if not c.random_only) + ".",
        "",
        "| road | load | controller | a_w (m/s²) | a_w reduction | peak (m/s²) | peak reduction "
        "| comfort class | max stroke (mm) | max force (N) | limits |",
        "|---|---|---|---:|---:|---:|---:|---|---:|---:|---|",
    ]
    for r in rows:
        lim = "ok" if r["limits_ok"] else ", ".join(
            n for n, ok in (("stroke", r["stroke_ok"]), ("force", r["force_ok"]),
                            ("speed", r["speed_ok"])) if not ok) + " exceeded"
        red = "—" if r["controller"] == "non-isolated" else f"{r['reduction_a_w_pct']:.1f} %"
        redp = "—" if r["controller"] == "non-isolated" else f"{r['reduction_peak_pct']:.1f} %"
        lines.append(
            f"| {r['road']} | {r['load']} | {r['controller']} | {r['a_w']:.3f} | {red} | "
            f"{r['peak_acc']:.2f} | {redp} | {r['comfort_class']} | "
            f"{1e3 * r['max_stroke']:.1f} | {r['max_force']:.0f} | {lim} |")

    lines += ["", "## Beside the paper's claims", "",
              "| | paper | ours, best of any controller (both loads) | ours, best within every "
              "motor limit |", "|---|---:|---:|---:|"]
    for road in ("step", "watt"):
        cand = [r for r in rows if r["road"] == road and r["controller"] != "non-isolated"]
        by_ctrl = {}
        for r in cand:
            by_ctrl.setdefault(r["controller"], []).append(r)
        any_best = max(min(x["reduction_a_w_pct"] for x in v) for v in by_ctrl.values())
        ok = [min(x["reduction_a_w_pct"] for x in v) for v in by_ctrl.values()
              if all(x["limits_ok"] for x in v)]
        ok_best = f"{max(ok):.1f} %" if ok else "none"
        lines.append(f"| {road} | {PAPER_CLAIMS[road]['reduction_pct']:.0f} % | "
                     f"{any_best:.1f} % | {ok_best} |")
    lc = result["load_change"]
    ad, fx = lc["MRAC adapting"], lc["MRAC, Γ = 0"]
    lines += [
        "",
        "Reductions of a controller are the worse of its two loads. The paper's passive peaks "
        "(step 12.5 / −3.5 m/s², Watt 0.4 / −2.8 m/s²) cannot be matched in absolute terms: it "
        "gives neither the step height nor the body inertia, and its speed only implicitly.",
        "",
        _differences(rows),
        "",
        "## MRAC adapting to a passenger who joins during the ride",
        "",
        f"The Table 5 specialist (78 kg) joins at t = {0.2 * result['duration_s']:g} s; a Watt "
        f"hump follows at t ≈ {0.36 * result['duration_s']:g} s. The controller is not told.",
        "",
        "| | peak heave tracking error (mm) | heave tracking error, last second (mm) | "
        "stroke, last second (mm) | a_w (m/s²) |",
        "|---|---:|---:|---:|---:|",
        f"| MRAC adapting | {1e3 * ad['peak_heave_error_m']:.2f} | "
        f"{1e3 * ad['final_heave_error_m']:.3f} | {1e3 * ad['final_stroke_m']:.2f} | "
        f"{ad['a_w']:.3f} |",
        f"| same MRAC, Γ = 0 | {1e3 * fx['peak_heave_error_m']:.2f} | "
        f"{1e3 * fx['final_heave_error_m']:.3f} | {1e3 * fx['final_stroke_m']:.2f} | "
        f"{fx['a_w']:.3f} |",
        "",
    ]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Files and figures


def write_results(result, out) -> list:
    """Write the study's files into `out`: ``paper_reproduction.md`` (tables beside the paper's
    claims), ``paper_reproduction.json`` (per scenario and controller: metrics, reductions,
    limits), ``paper_reproduction_<road>_<load>.png`` (patient acceleration per controller),
    ``mrac_tracking_<road>.png`` and ``mrac_load_change.png`` (tracking and tracking error).
    Returns the paths written."""
    from .. import io
    from ..report import plots  # plots first: it selects the Agg backend
    import matplotlib.pyplot as plt

    out = Path(out)
    written = [io.write_json(out / "paper_reproduction.json", summary(result)),
               io.atomic_write_text(out / "paper_reproduction.md",
                                    markdown(result) + _figure_list())]
    trajs = result["trajectories"]
    duration = result["duration_s"]
    stroke_limit = 1e3 * float(P.get_path(P.Params(), "motor.stroke_limit"))
    styles = ("-", "--", "-.", ":", (0, (5, 1, 1, 1)))
    for road in ROADS:
        for load in LOADS:
            fig, ax = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
            k = 0
            for (rd, ld, label), tr in trajs.items():
                if rd != road or ld != load:
                    continue
                t = np.asarray(tr.t)
                keep = t <= WINDOW
                iso = label != "non-isolated"
                st = dict(color=f"C{k}" if iso else "0.6", ls=styles[k % len(styles)],
                          lw=1.3 if iso else 1.0)
                k += iso
                ax[0].plot(t[keep], np.asarray(tr.pelvis_acc)[keep], label=label, **st)
                if iso:
                    s = np.asarray(tr.stroke)[keep]
                    unit = int(np.argmax(np.max(np.abs(s), axis=0)))
                    ax[1].plot(t[keep], 1e3 * s[:, unit], label=label, **st)
            for sign in (1, -1):
                ax[1].axhline(sign * stroke_limit, color="C3", lw=0.9, ls="--",
                              label="stroke limit" if sign > 0 else None)
            ax[0].set_ylabel("patient vertical acceleration (m/s²)")
            ax[1].set_ylabel("AVI stroke, unit that moves most (mm)")
            ax[1].set_xlabel("time (s)")
            ax[0].set_title(f"{road} at {SPEED_KMH:g} km/h, {load} load (first {WINDOW:g} s)")
            for a in ax:
                a.grid(alpha=0.3)
            ax[0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
            ax[1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
            written.append(plots.save_figure(fig, out / f"paper_reproduction_{road}_{load}.png"))
        written.append(_tracking(
            trajs[(road, "table5", "MRAC, λ = 0.5 Hz")], out / f"mrac_tracking_{road}.png",
            f"MRAC tracking its reference model, {road}, Table 5 load (unknown to it)"))
    lc = result["load_change"]
    written.append(_tracking(lc["MRAC adapting"]["traj"], out / "mrac_load_change.png",
                             f"MRAC, specialist joins at t = {0.2 * duration:g} s "
                             f"(Watt hump at {0.36 * duration:g} s)",
                             compare=lc["MRAC, Γ = 0"]["traj"]))
    return written


def _tracking(tr, path, title, compare=None):
    from ..report import plots  # noqa: F401  (selects the Agg backend)
    import matplotlib.pyplot as plt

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
    return plots.save_figure(fig, path)


def _figure_list():
    lines = [""]
    for road in ROADS:
        for load in LOADS:
            lines += [f"![{road} at {SPEED_KMH:g} km/h, {load} load: the patient's acceleration "
                      f"and the largest AVI stroke under each controller, the stroke limit "
                      f"dashed](paper_reproduction_{road}_{load}.png)", ""]
        lines += [f"![MRAC tracking its reference model on the {road}, Table 5 load (the "
                  f"paper's Figs. 14–15)](mrac_tracking_{road}.png)", ""]
    lines += ["![MRAC while the specialist joins during the ride, against the same MRAC with "
              "Γ = 0](mrac_load_change.png)", ""]
    return "\n".join(lines)


