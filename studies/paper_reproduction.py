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

from ambujax.analysis import reproduce as R
from ambujax import use_float64  # noqa: E402

use_float64()  # ambujax's figures are float64 (import ambujax changes no JAX setting)


def run(out: Path, duration: float = 10.0) -> dict:
    """Run the study and write its files into `out` (`ambujax.analysis.reproduce.write_results`)."""
    result = R.run(duration)
    R.write_results(result, out)
    return result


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
