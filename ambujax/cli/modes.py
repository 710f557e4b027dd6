"""``ambujax modes``: natural frequencies, damping ratios and mode shapes."""

from __future__ import annotations

import json
from pathlib import Path

from ._common import KMH, add_common, check_out_folder, check_retired_config, positive_float
from ._common import shown


def add_parser(sub) -> None:
    """Add this subcommand to the ``ambujax`` parser's subparsers."""
    mod = sub.add_parser("modes", help="natural frequencies, damping ratios and mode shapes")
    add_common(mod)
    mod.add_argument("--speed-kmh", type=positive_float, default=20.0, metavar="KMH",
                     help="speed for the transmissibility plot of --out (km/h)")
    mod.set_defaults(handler=run)


def run(args) -> int:
    from .. import model as M
    from .. import modes

    from .. import params as P

    check_retired_config(args)
    check_out_folder(args.out)
    params = P.load_case(args.load)
    model = M.build_model(params, args.model)
    result = modes.modes(model)
    if args.out is not None:
        from .. import io
        from ..report import plots

        out = Path(args.out)
        io.write_json(out / f"modes_{args.model}.json", result)
        plots.plot_transmissibility(params, out / f"transmissibility_{args.model}.png",
                                    config=args.model, speed=args.speed_kmh * KMH)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{args.model} model, {args.load} load: {len(result)} modes")
        print(f"  {'f_n (Hz)':>9} {'zeta (-)':>9}  dominant DOF (energy share, %)")
        for d in result:
            tag = "  overdamped pole" if d["overdamped"] else ""
            print(f"  {shown(d['frequency_hz'])[0]:>9} {shown(d['damping_ratio'])[0]:>9}  "
                  f"{d['dominant_dof']} ({shown(100 * d['energy_share'])[0]} %){tag}")
    return 0
