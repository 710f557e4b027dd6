"""What the subcommands share: argument types, exit codes, the --out check, JSON output."""

from __future__ import annotations

import argparse
from pathlib import Path

KMH = 1.0 / 3.6  # (m/s) per (km/h)
EXIT_BAD_INPUT = 2
"""Exit code for input the library refused (the message says what to change)."""
EXIT_FAILED_RIDE = 3
"""Exit code when a simulation ran but failed (non-finite, diverged): no result to report."""


def number(text, rule, words):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if rule.bad(v):
        raise argparse.ArgumentTypeError(f"{text!r} must be {words}")
    return v


def positive_float(text):
    from .._checks import POSITIVE

    return number(text, POSITIVE, "a finite positive number")


def nonneg_float(text):
    from .._checks import NONNEGATIVE

    return number(text, NONNEGATIVE, "a finite number >= 0")


def add_common(p) -> None:
    """The options every one-ride subcommand has (simulate, modes)."""
    p.add_argument("--config", choices=("nonisolated", "isolated"), default="isolated",
                   help="7-DOF ambulance with a rigid compartment, or 10-DOF with four AVI units")
    p.add_argument("--load", choices=("nominal", "table5"), default="nominal",
                   help="compartment load case (table5: the paper's specialist, 78 kg)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--out", type=Path, default=None,
                   help="folder to write CSV and PNG results into")


def add_design_option(p) -> None:
    """The ``--design FILE`` option of the commands that evaluate one design."""
    p.add_argument("--design", type=Path, default=None, metavar="FILE",
                   help="design.toml or design.json written by 'ambujax optimize' (default: the "
                        "paper's design)")


def check_out_folder(out) -> None:
    """Refuse an --out that exists and is not a folder, before any compute."""
    if out is not None and Path(out).exists() and not Path(out).is_dir():
        raise ValueError(f"--out {out} is a file, not a folder; give a folder for the results.")


def jsonable(obj):
    from ..io import to_jsonable

    return to_jsonable(obj)
