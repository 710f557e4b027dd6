"""``ambujax simulate``: one ride of any registered controller, its comfort and motor metrics."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from ._common import (EXIT_BAD_INPUT, EXIT_FAILED_RIDE, KMH, add_common, check_out_folder,
                      check_retired_config, jsonable, nonneg_float, positive_float, shown,
                      slow_phase)


def add_parser(sub) -> None:
    """Add this subcommand to the ``ambujax`` parser's subparsers."""
    sim = sub.add_parser("simulate", help="simulate one ride and print comfort and motor metrics")
    add_common(sim)
    from .. import controllers

    sim.add_argument("--controller", choices=controllers.names(), default=None,
                     help="a registered controller: "
                          + "; ".join(f"{n}: {controllers.get(n).summary}"
                                      for n in controllers.names())
                          + " (the model-based ones are designed on the nominal load; default: "
                            "passive, or the controller of --design)")
    sim.add_argument("--design", type=Path, default=None, metavar="FILE",
                     help="a design.toml or design.json written by 'ambujax optimize': its "
                          "vehicle and controller settings (with another --controller: its "
                          "vehicle only)")
    sim.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                     help="set a tunable of the controller (e.g. skyhook.gain=5000, "
                          "mrac.lam=3.1,3.1,6.3) or a vehicle parameter by its path (e.g. "
                          "air_spring.volume=0.01), in SI units; repeat for several")
    sim.add_argument("--road", default="watt",
                     help="step, watt, iso8608:CLASS[:SEED] (e.g. iso8608:C) or FILE.csv "
                          "(columns x,z_left,z_right in m)")
    sim.add_argument("--speed-kmh", type=positive_float, default=None, metavar="KMH",
                     help="vehicle speed in km/h (default: 20; 60 on iso8608 roads)")
    sim.add_argument("--duration", type=positive_float, default=10.0, metavar="S",
                     help="simulated time (s)")
    sim.add_argument("--dt", type=positive_float, default=1e-3, metavar="S",
                     help="controller sample interval (s); refused when too coarse for the "
                          "model's fastest mode (the dt rule, ambujax.validation)")
    sim.add_argument("--allow-coarse-dt", action="store_true",
                     help="run a --dt that breaks the dt rule anyway, with a warning")
    sim.add_argument("--skyhook-gain", type=nonneg_float, default=None, metavar="NS_PER_M",
                     help="skyhook damping per AVI unit (N s/m); short for --set skyhook.gain= "
                          "(default: the controller's or the design's)")
    sim.add_argument("--mrac-lambda-hz", type=positive_float, default=None, metavar="HZ",
                     help="MRAC reference-model natural frequency, all axes (Hz) (default: the "
                          "controller's or the design's)")
    sim.add_argument("--mrac-zeta", type=positive_float, default=None, metavar="ZETA",
                     help="MRAC reference-model damping ratio, all axes (default: the "
                          "controller's or the design's)")
    sim.add_argument("--mrac-gamma", type=nonneg_float, default=None, metavar="GAMMA",
                     help="MRAC adaptation rate of all three laws (0: adaptation off) (default: "
                          "the controller's or the design's)")
    sim.add_argument("--join-at", type=positive_float, default=None, metavar="T",
                     help="the Table 5 specialist (78 kg) joins the compartment at T seconds "
                          "(default: nobody joins)")
    sim.set_defaults(handler=run)


def run(args) -> int:
    from .. import comfort
    from .. import params as P
    from .. import road as R
    from .. import simulation as S

    check_retired_config(args)
    name, params, controller = _controller(args)
    args.controller = name
    if args.model == "nonisolated" and args.controller != "passive":
        raise ValueError(f"--controller {args.controller} needs the AVI motors; use --model "
                         "isolated (or --controller passive).")
    if args.join_at is not None and not args.join_at < args.duration:
        raise ValueError(f"--join-at {args.join_at:g} s must lie inside the ride (before "
                         f"--duration {args.duration:g} s).")
    check_out_folder(args.out)
    road = R.with_track(R.parse_road(args.road), params.geometry.track)
    speed_kmh = args.speed_kmh
    if speed_kmh is None:
        speed_kmh = 60.0 if args.road.startswith("iso8608") else 20.0
    params = P.load_case(args.load, params)
    change = None if args.join_at is None else S.LoadChange.table5(args.join_at, params)
    from .. import design as D

    # The first ride of a process compiles it (tens of seconds on a small machine): say so when
    # it takes more than 2 s.
    with slow_phase("simulate", f"compiling and running the ride ({shown(args.duration)[0]} s "
                                f"at {shown(1 / args.dt)[0]} Hz; the first call compiles)..."):
        traj = S.simulate(params, road, controller, config=args.model, speed=speed_kmh * KMH,
                          duration=args.duration, dt=args.dt, load_change=change,
                          allow_coarse_dt=args.allow_coarse_dt)
        metrics = {k: float(v) for k, v in S.ride_metrics(traj).items()}
        status = int(S.ride_status(traj))  # the one status every pipeline reports
        ok = status == S.STATUS_OK
        # The non-isolated ambulance has no AVI units: it has no motor limits to hold.
        limits = ({} if args.model == "nonisolated" else
                  D.ride_limits(D.ride_outputs(traj, params), params,
                                random=args.road.startswith("iso8608")))
    limits_ok = (None if not limits else
                 ok and all(v["margin"] >= 0 for v in limits.values() if v["applies"]))
    result = {
        "a_w": metrics["a_w"],
        "vdv": metrics["vdv"],
        "mtvv": metrics["mtvv"],
        "peak_acc": metrics["peak_acc"],
        "max_stroke": metrics["max_stroke"],
        "max_force": metrics["max_force"],
        "comfort_class": comfort.comfort_class(metrics["a_w"]) if ok else None,
        "a_w_head": metrics["a_w_head"],
        "max_speed": metrics["max_speed"],
        "rms_force": metrics["rms_force"],
        "limits": {name: {"value": v["value"], "limit": v["limit"], "unit": v["unit"],
                          "margin_pct": 100.0 * v["margin"], "applies": v["applies"]}
                   for name, v in limits.items()},
        "limits_ok": limits_ok,
        "units": {k: S.METRICS[k][0] for k in ("a_w", "vdv", "mtvv", "peak_acc", "max_stroke",
                                                "max_force", "a_w_head", "max_speed",
                                                "rms_force")},
        "status": S.status_word(status),
        "reason": S.status_message(status),
        "model": args.model,
        "controller": args.controller,
        "road": args.road,
        "speed_kmh": speed_kmh,
        "load": args.load,
    }
    if args.out is not None:
        from .. import io
        from ..report import plots

        out = Path(args.out)
        written = []
        try:
            written.append(io.write_json(out / "metrics.json", result))  # a failed ride's too
            if ok:
                written.append(io.write_csv(out / "trajectory.csv", _trajectory_columns(traj)))
                plots.plot_trajectory(traj, out / "trajectory.png",
                                      title=f"{args.model}, {args.controller}, {args.road}, "
                                            f"{speed_kmh:g} km/h, {args.load} load")
                written.append(out / "trajectory.png")
        except OSError as e:  # the ride is computed: print it below rather than lose it
            result["write_error"] = f"could not write into {out} ({e.strerror or e})"
        result["written"] = [str(p) for p in written]
    if args.json:
        print(json.dumps(jsonable(result), allow_nan=False))
    elif ok:
        units = {k: S.METRICS[k][0] for k in ("a_w", "vdv", "mtvv", "peak_acc", "max_stroke",
                                              "max_force", "a_w_head", "max_speed",
                                              "rms_force")}
        print(f"{args.model} / {args.controller} / {args.road} at {shown(speed_kmh)[0]} km/h, "
              f"{args.load} load, {shown(args.duration)[0]} s")
        for k, u in units.items():
            num, unit = shown(result[k], u)
            print(f"  {k:<12} {num:>10} {unit}")
        print(f"  {'comfort':<12} {result['comfort_class']}")
        print(_limits_text(limits, limits_ok))
        for path in result.get("written", []):
            print(f"  wrote {path}")
    if "write_error" in result:
        print(f"ambujax simulate: {result['write_error']}; the ride's figures are printed above "
              "instead.", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not ok:  # a failed ride has no comfort numbers: say why, on one line, and fail
        print(f"ambujax simulate: the ride failed ({result['status']}): {result['reason']}; no "
              "comfort metrics.", file=sys.stderr)
        return EXIT_FAILED_RIDE
    return 0


def _limits_text(limits: dict, limits_ok: bool | None) -> str:
    """The limits table of the text output: each limit's value, rating and margin
    (1 − value / limit, positive inside), violations marked."""
    if not limits:
        return "  limits: none (the non-isolated ambulance has no AVI units)"
    lines = ["  limits (margin = 1 - value / limit):"]
    for v in limits.values():
        mark = "" if not v["applies"] else ("  OVER THE LIMIT" if v["margin"] < 0 else "")
        note = "" if v["applies"] else "  (applies on random roads only)"
        (num, unit), (lim, _) = shown(v["value"], v["unit"]), shown(v["limit"], v["unit"])
        lines.append(f"    {v['label']:<20} {num:>8} {unit:<4} of {lim:>6} {unit:<4} "
                     f"{shown(100 * v['margin'], sign=True)[0]:>7} %{mark}{note}")
    over = [v["label"] for v in limits.values() if v["applies"] and not v["margin"] >= 0]
    lines.append(f"  limits held: {'yes' if limits_ok else 'NO (' + ', '.join(over) + ')'}")
    return "\n".join(lines)


_SHORTCUTS = (("skyhook_gain", "--skyhook-gain", "skyhook", ("gain",), 1.0),
              ("mrac_lambda_hz", "--mrac-lambda-hz", "mrac", ("lam",), 2 * math.pi),
              ("mrac_zeta", "--mrac-zeta", "mrac", ("zeta",), 1.0),
              ("mrac_gamma", "--mrac-gamma", "mrac", ("gamma_x", "gamma_r", "gamma_theta"), 1.0))
"""Command-line shortcuts for controller tunables: (attribute, option, controller, tunables,
factor from the option's unit to the tunable's)."""


def _setting(text):
    """``NAME=VALUE`` of ``--set``: the name and the value (a number or comma-separated
    numbers)."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise ValueError(f"--set {text!r}: write NAME=VALUE, e.g. skyhook.gain=5000 or "
                         "air_spring.volume=0.01.")
    try:
        numbers = [float(v) for v in value.split(",")]
    except ValueError:
        raise ValueError(f"--set {text!r}: the value must be a number or comma-separated "
                         "numbers (SI units).") from None
    return name.strip(), np.asarray(numbers[0] if len(numbers) == 1 else numbers)


def _controller(args):
    """(controller name, nominal vehicle, controller) of ``ambujax simulate``: the design file's
    vehicle and settings, then the shortcuts and ``--set`` values, checked before any compute.
    A model-based controller is designed on the nominal vehicle (the load is not known to it)."""
    from .. import controllers
    from .. import design as D
    from .. import params as P

    values, name = {}, args.controller
    if args.design is not None:
        owner, values = D.read_design(args.design)
        if name is not None and name != owner:  # keep the hardware, drop the other's settings
            values = {k: v for k, v in values.items() if D.resolve(k, owner)[0] == "param"}
            print(f"note: {args.design} is a design of the controller {owner!r}; the ride uses "
                  f"its vehicle values with {name!r} at its default settings (leave out "
                  "--controller to ride the design's own).", file=sys.stderr)
        name = name or owner
    name = name or "passive"
    for attr, option, ctrl, tunables, factor in _SHORTCUTS:
        value = getattr(args, attr)
        if value is not None:
            if ctrl != name:
                raise ValueError(f"{option} sets the {ctrl} controller; this ride's controller is "
                                 f"{name!r} (--controller {ctrl}).")
            values.update({f"{ctrl}.{t}": np.asarray(value * factor) for t in tunables})
    for text in args.set:
        key, value = _setting(text)
        D.resolve(key, name)  # an unknown name, or another controller's, says what is valid
        values[key] = value
    params, settings = P.Params(), {}
    for key, value in values.items():
        kind, target = D.resolve(key, name)
        if kind == "param":
            shape = np.shape(P.get_path(params, key))
            if np.ndim(value) and np.shape(value) != shape:
                raise ValueError(f"--set {key}: {np.size(value)} values given; {key} takes "
                                 f"{'one number' if not shape else f'shape {shape}'}.")
            params = P.set_path(params, key, np.broadcast_to(value, shape))
        else:
            settings[target] = value
    P.validate(params)
    return name, params, controllers.get(name).make(params, settings)


def _trajectory_columns(traj):
    import numpy as np

    cols = {"t_s": traj.t}
    corners = ("fl", "fr", "rl", "rr")
    for i, c in enumerate(corners):
        cols[f"road_{c}_m"] = traj.road[:, i]
    cols["pelvis_acc_m_s2"] = traj.pelvis_acc
    cols["head_acc_m_s2"] = traj.head_acc
    cols["pelvis_wk_m_s2"] = traj.pelvis_wk
    cols["head_wj_m_s2"] = traj.head_wj
    cols["pelvis_disp_m"] = traj.patient_disp[:, 0]
    cols["body_heave_m"] = traj.body_disp
    for i, c in enumerate(corners):
        cols[f"stroke_{c}_m"] = traj.stroke[:, i]
    for i, c in enumerate(corners):
        cols[f"force_{c}_N"] = traj.force[:, i]
    return {k: np.asarray(v) for k, v in cols.items()}
