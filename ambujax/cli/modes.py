"""``ambujax modes``: natural frequencies, damping ratios and mode shapes."""

from __future__ import annotations

import json
from pathlib import Path

from ._common import KMH, add_common, check_out_folder, positive_float


def add_parser(sub) -> None:
    """Add this subcommand to the ``ambujax`` parser's subparsers."""
    mod = sub.add_parser("modes", help="natural frequencies, damping ratios and mode shapes")
    add_common(mod)
    mod.add_argument("--speed-kmh", type=positive_float, default=20.0,
                     help="speed for the transmissibility plot (km/h)")
    mod.set_defaults(handler=run)


def run(args) -> int:
    from .. import model as M
    from .. import modes

    check_out_folder(args.out)
    from .. import params as P

    params = P.load_case(args.load)
    model = M.build_model(params, args.config)
    result = modes.modes(model)
    if args.out is not None:
        from .. import io
        from ..report import plots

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
