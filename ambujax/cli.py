"""The ``ambujax`` command line.

Speeds are given in km/h at the command line (m/s in the Python API). Every subcommand rejects
unknown options with a message naming them.

    ambujax simulate --config isolated --controller skyhook --road watt --speed-kmh 20
    ambujax modes --config nonisolated --json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

KMH = 1.0 / 3.6  # (m/s) per (km/h)
EXIT_BAD_INPUT = 2
"""Exit code for input the library refused (the message says what to change)."""
EXIT_FAILED_RIDE = 3
"""Exit code when a simulation ran but failed (non-finite, diverged): no result to report."""


def _number(text, rule, words):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if rule.bad(v):
        raise argparse.ArgumentTypeError(f"{text!r} must be {words}")
    return v


def _positive_float(text):
    from ._checks import POSITIVE

    return _number(text, POSITIVE, "a finite positive number")


def _nonneg_float(text):
    from ._checks import NONNEGATIVE

    return _number(text, NONNEGATIVE, "a finite number >= 0")


def _parser():
    parser = argparse.ArgumentParser(
        prog="ambujax",
        description="Active vibration isolation of an ambulance patient compartment.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(p):
        p.add_argument("--config", choices=("nonisolated", "isolated"), default="isolated",
                       help="7-DOF ambulance with a rigid compartment, or 10-DOF with four AVI units")
        p.add_argument("--load", choices=("nominal", "table5"), default="nominal",
                       help="compartment load case (table5: the paper's specialist, 78 kg)")
        p.add_argument("--json", action="store_true", help="print the result as JSON")
        p.add_argument("--out", type=Path, default=None,
                       help="folder to write CSV and PNG results into")

    sim = sub.add_parser("simulate", help="simulate one ride and print comfort and motor metrics")
    common(sim)
    from . import controllers

    sim.add_argument("--controller", choices=controllers.names(), default=None,
                     help="a registered controller: "
                          + "; ".join(f"{n}: {controllers.get(n).summary}"
                                      for n in controllers.names())
                          + " (the model-based ones are designed on the nominal load; default: "
                            "passive, or the controller of --design)")
    sim.add_argument("--design", type=Path, default=None, metavar="FILE",
                     help="a design.toml or design.json written by 'ambujax optimize': its "
                          "vehicle and controller settings")
    sim.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                     help="set a tunable of the controller (e.g. skyhook.gain=5000, "
                          "mrac.lam=3.1,3.1,6.3) or a vehicle parameter by its path (e.g. "
                          "air_spring.volume=0.01), in SI units; repeat for several")
    sim.add_argument("--road", default="watt",
                     help="step, watt, iso8608:CLASS[:SEED] (e.g. iso8608:C) or FILE.csv "
                          "(columns x,z_left,z_right in m)")
    sim.add_argument("--speed-kmh", type=_positive_float, default=None,
                     help="vehicle speed in km/h (default 20; 60 on iso8608 roads)")
    sim.add_argument("--duration", type=_positive_float, default=10.0, help="simulated time (s)")
    sim.add_argument("--dt", type=_positive_float, default=1e-3,
                     help="controller sample interval (s); refused when too coarse for the "
                          "model's fastest mode (the dt rule, ambujax.validation)")
    sim.add_argument("--allow-coarse-dt", action="store_true",
                     help="run a --dt that breaks the dt rule anyway, with a warning")
    sim.add_argument("--skyhook-gain", type=_nonneg_float, default=None,
                     help="skyhook damping per AVI unit (N s/m); short for --set skyhook.gain=")
    sim.add_argument("--mrac-lambda-hz", type=_positive_float, default=None,
                     help="MRAC reference-model natural frequency, all axes (Hz)")
    sim.add_argument("--mrac-zeta", type=_positive_float, default=None,
                     help="MRAC reference-model damping ratio, all axes")
    sim.add_argument("--mrac-gamma", type=_nonneg_float, default=None,
                     help="MRAC adaptation rate of all three laws (0: adaptation off)")
    sim.add_argument("--join-at", type=_positive_float, default=None, metavar="T",
                     help="the Table 5 specialist (78 kg) joins the compartment at T seconds")

    rep = sub.add_parser("reproduce", help="run the paper-reproduction study")
    rep.add_argument("--json", action="store_true", help="print the result as JSON")
    rep.add_argument("--out", type=Path, default=None, help="folder for tables and figures")
    rep.add_argument("--duration", type=_positive_float, default=10.0, help="simulated time (s)")

    opt = sub.add_parser("optimize", help="tune the AVI hardware and the MRAC together")
    opt.add_argument("--config", type=Path, default=None,
                     help="design TOML file (default: the built-in scenario set and variables)")
    again = opt.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue the run in --out from its last good checkpoint")
    again.add_argument("--overwrite", action="store_true",
                       help="start a new run in --out even if it holds one: the earlier run's "
                            "files are moved into OUT/previous-<UTC time>/ (nothing is deleted)")
    opt.add_argument("--max-iter", type=int, default=None, help="total iterations")
    opt.add_argument("--json", action="store_true", help="print the result as JSON")
    opt.add_argument("--out", type=Path, default=Path("results/optimize"),
                     help="folder for the run (manifest, log, checkpoints, design and figures); "
                          "a folder that holds a run needs --resume or --overwrite")

    mod = sub.add_parser("modes", help="natural frequencies, damping ratios and mode shapes")
    common(mod)
    mod.add_argument("--speed-kmh", type=_positive_float, default=20.0,
                     help="speed for the transmissibility plot (km/h)")

    # Subcommands that live in their own modules: each module's ``add_cli(subparsers)`` adds its
    # parser and sets ``handler`` (a function of the parsed args returning an exit code).
    import importlib
    import importlib.util

    for name in _EXTENSION_MODULES:
        if importlib.util.find_spec(f"ambujax.{name}") is not None:
            importlib.import_module(f"ambujax.{name}").add_cli(sub)
    return parser


_EXTENSION_MODULES = ("sweep", "sensitivity", "bench")


def _params(load):
    from . import params as P

    return P.load_case(load)


def cmd_simulate(args) -> int:
    import numpy as np

    from . import comfort
    from . import params as P
    from . import road as R
    from . import simulation as S

    name, params, controller = _controller(args)
    args.controller = name
    if args.config == "nonisolated" and args.controller != "passive":
        raise ValueError(f"--controller {args.controller} needs the AVI motors; use --config "
                         "isolated (or --controller passive).")
    if args.join_at is not None and not args.join_at < args.duration:
        raise ValueError(f"--join-at {args.join_at:g} s must lie inside the ride (before "
                         f"--duration {args.duration:g} s).")
    _check_out_folder(args.out)
    road = R.parse_road(args.road)
    speed_kmh = args.speed_kmh
    if speed_kmh is None:
        speed_kmh = 60.0 if args.road.startswith("iso8608") else 20.0
    params = P.load_case(args.load, params)
    change = None if args.join_at is None else S.LoadChange.table5(args.join_at, params)
    traj = S.simulate(params, road, controller, config=args.config, speed=speed_kmh * KMH,
                      duration=args.duration, dt=args.dt, load_change=change,
                      allow_coarse_dt=args.allow_coarse_dt)
    metrics = {k: float(v) for k, v in S.ride_metrics(traj).items()}
    ok = int(traj.status) == S.STATUS_OK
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
        "status": S.status_word(traj.status),
        "reason": S.status_message(traj.status),
        "config": args.config,
        "controller": args.controller,
        "road": args.road,
        "speed_kmh": speed_kmh,
        "load": args.load,
    }
    if args.out is not None:
        from . import io, plots

        out = Path(args.out)
        written = [io.write_json(out / "metrics.json", result)]  # a failed ride's record too
        if ok:
            written.append(io.write_csv(out / "trajectory.csv", _trajectory_columns(traj)))
            plots.plot_trajectory(traj, out / "trajectory.png",
                                  title=f"{args.config}, {args.controller}, {args.road}, "
                                        f"{speed_kmh:g} km/h, {args.load} load")
            written.append(out / "trajectory.png")
        result["written"] = [str(p) for p in written]
    if args.json:
        print(json.dumps(_jsonable(result), allow_nan=False))
    elif ok:
        units = {k: S.METRICS[k][0] for k in ("a_w", "vdv", "mtvv", "peak_acc", "max_stroke",
                                              "max_force", "a_w_head", "max_speed",
                                              "rms_force")}
        print(f"{args.config} / {args.controller} / {args.road} at {speed_kmh:g} km/h, "
              f"{args.load} load, {args.duration:g} s")
        for k, u in units.items():
            print(f"  {k:<12} {np.format_float_positional(result[k], 4, trim='-'):>12} {u}")
        print(f"  {'comfort':<12} {result['comfort_class']}")
        for path in result.get("written", []):
            print(f"  wrote {path}")
    if not ok:  # a failed ride has no comfort numbers: say why, on one line, and fail
        print(f"ambujax simulate: the ride failed ({result['status']}): {result['reason']}; no "
              "comfort metrics.", file=sys.stderr)
        return EXIT_FAILED_RIDE
    return 0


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
    from . import controllers
    from . import design as D
    from . import params as P

    values, name = {}, args.controller
    if args.design is not None:
        owner, values = D.read_design(args.design)
        if name is not None and name != owner:  # keep the hardware, drop the other's settings
            values = {k: v for k, v in values.items() if D.resolve(k, owner)[0] == "param"}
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
            params = P.set_path(params, key, np.broadcast_to(value, np.shape(P.get_path(
                params, key))))
        else:
            settings[target] = value
    P.validate(params)
    return name, params, controllers.get(name).make(params, settings)


class _Progress:
    """A one-line progress bar on a terminal, a line every 10 iterations otherwise."""

    def __init__(self, total, stream):
        self.total, self.stream = total, stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()

    def __call__(self, rec):
        i = rec["iteration"] + 1
        if rec.get("accepted"):
            text = (f"iter {i:4d}/{self.total}  objective {rec['objective']:.4f}  "
                    f"worst margin {-rec['worst_constraint']:+.3f}")
        else:
            text = f"iter {i:4d}/{self.total}  trial step rejected (step x{rec['step_scale']:g})"
        width = 20
        bar = "#" * int(width * i / max(self.total, 1))
        line = f"[{bar:<{width}}] {text}"
        if self.tty:
            print("\r" + line, end="" if i < self.total else "\n", file=self.stream, flush=True)
        elif i % 10 == 0 or i == self.total or not rec.get("accepted"):
            print(line, file=self.stream, flush=True)


def cmd_optimize(args) -> int:
    from . import optimize as O

    if args.max_iter is not None and args.max_iter < 0:
        raise ValueError(f"--max-iter {args.max_iter} must be >= 0 (the total number of "
                         "iterations).")
    _check_out_folder(args.out)
    cfg = O.load_config(args.config) if args.config is not None else {}
    # The folder rules first, so that a refusal does not wait for the problem to compile.
    O.check_out_folder(args.out, O.settings_from_config(cfg), {"config": cfg},
                       resume=args.resume, overwrite=args.overwrite)
    problem, settings, run = O.problem_from_config(cfg)
    max_iter = args.max_iter if args.max_iter is not None else run["max_iter"]
    names = [O.Scenario(**s).name for s in run["scenarios"]]
    progress = _Progress(max_iter, sys.stderr)
    result = O.optimize(problem, max_iter=max_iter, settings=settings, out=args.out,
                        resume=args.resume, overwrite=args.overwrite,
                        checkpoint_every=run["checkpoint_every"],
                        progress=progress, config_meta={"config": cfg})
    summary = O.write_results(problem, result, args.out, names)
    if args.json:
        print(json.dumps(_jsonable(summary)))
    else:
        print((Path(args.out) / "optimized_design.md").read_text())
        print(f"wrote {Path(args.out) / 'design.toml'}, design.json, convergence.png, "
              "optimized_design.md, log.jsonl")
    return 0


def _check_out_folder(out) -> None:
    """Refuse an --out that exists and is not a folder, before any compute."""
    if out is not None and Path(out).exists() and not Path(out).is_dir():
        raise ValueError(f"--out {out} is a file, not a folder; give a folder for the results.")


def _jsonable(obj):
    from .io import to_jsonable

    return to_jsonable(obj)


def cmd_reproduce(args) -> int:
    from . import reproduce as R

    _check_out_folder(args.out)
    if args.out is not None:
        import sys as _sys

        here = Path(__file__).resolve().parent.parent / "studies"
        if (here / "paper_reproduction.py").exists():
            _sys.path.insert(0, str(here))
            import paper_reproduction

            result = paper_reproduction.run(Path(args.out), args.duration)
        else:
            from . import io

            result = R.run(args.duration)
            io.write_json(Path(args.out) / "paper_reproduction.json", R.summary(result))
            io.atomic_write_text(Path(args.out) / "paper_reproduction.md", R.markdown(result))
    else:
        result = R.run(args.duration)
    if args.json:
        print(json.dumps(R.summary(result)))
    else:
        print(R.markdown(result))
    return 0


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


def cmd_modes(args) -> int:
    from . import model as M
    from . import modes

    _check_out_folder(args.out)
    params = _params(args.load)
    model = M.build_model(params, args.config)
    result = modes.modes(model)
    if args.out is not None:
        from . import io, plots

        out = Path(args.out)
        io.write_json(out / f"modes_{args.config}.json", result)
        plots.plot_transmissibility(params, out / f"transmissibility_{args.config}.png",
                                    config=args.config, speed=args.speed_kmh * KMH)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{args.config} model, {args.load} load: {len(result)} modes")
        print(f"  {'f_n (Hz)':>9} {'zeta':>7}  dominant DOF (energy share)")
        for d in result:
            tag = "  overdamped pole" if d["overdamped"] else ""
            print(f"  {d['frequency_hz']:9.3f} {d['damping_ratio']:7.3f}  {d['dominant_dof']} "
                  f"({d['energy_share']:.0%}){tag}")
    return 0


def main(argv=None) -> int:
    import warnings

    from .recorder import RunFolderWarning

    parser = _parser()
    args = parser.parse_args(argv)
    handlers = {"simulate": cmd_simulate, "modes": cmd_modes, "reproduce": cmd_reproduce,
                "optimize": cmd_optimize}
    handler = handlers.get(args.command) or args.handler
    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        # Run-folder warnings (a damaged checkpoint skipped, an earlier run moved aside) are
        # for the user: one plain line on stderr, every time. Others as Python shows them.
        if issubclass(category, RunFolderWarning):
            print(f"ambujax {args.command}: warning: {message}", file=sys.stderr, flush=True)
        else:
            shown(message, category, filename, lineno, file, line)

    with warnings.catch_warnings():
        warnings.simplefilter("always", RunFolderWarning)
        warnings.showwarning = show
        try:
            return handler(args)
        except ValueError as e:  # bad input the library rejected: say what to change
            print(f"ambujax {args.command}: error: {e}", file=sys.stderr)
            return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
