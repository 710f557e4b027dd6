"""What the subcommands share: argument types, exit codes, the --out check, JSON output, the
number format of the text outputs (`shown`, after `ambujax.report.fmt`), and the status lines and progress bars on
stderr (`status`, `slow_phase`, `Progress`)."""

from __future__ import annotations

import argparse
import contextlib
import sys
import threading
import time
from pathlib import Path

from ..io.progress import Progress as Progress

KMH = 1.0 / 3.6  # (m/s) per (km/h)
EXIT_BAD_INPUT = 2
"""Exit code for input the library refused (the message says what to change)."""
EXIT_FAILED_RIDE = 3
"""Exit code when a simulation ran but failed (non-finite, diverged): no result to report."""
MODELS = ("nonisolated", "isolated")
"""The vehicle models of ``--model``: 7-DOF with a rigid compartment, 10-DOF with four AVI
units."""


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
    """The options every one-ride subcommand has (simulate, modes): ``--model``, ``--load``,
    ``--json``, ``--out``, and the retired ``--config MODEL`` (hidden; `check_retired_config`
    refuses it)."""
    p.add_argument("--model", choices=MODELS, default="isolated",
                   help="the vehicle: nonisolated (7-DOF ambulance with a rigid compartment) or "
                        "isolated (10-DOF, the compartment on four AVI units)")
    p.add_argument("--config", default=None, help=argparse.SUPPRESS)
    p.add_argument("--load", choices=("nominal", "table5"), default="nominal",
                   help="compartment load case (table5: the paper's specialist, 78 kg)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--out", type=Path, default=None,
                   help="folder to write CSV and PNG results into")


def check_retired_config(args) -> None:
    """Refuse ``--config`` in simulate and modes, where it once named the vehicle model (now
    ``--model``); `ValueError` naming the new spelling."""
    if args.config is None:
        return
    if args.config in MODELS:
        raise ValueError(f"--config {args.config}: the vehicle model is chosen with --model now; "
                         f"use --model {args.config} (--config only names a TOML file, in "
                         "optimize and sweep).")
    raise ValueError(f"--config {args.config}: {args.command} takes no configuration file; "
                     f"choose the vehicle with --model {{{','.join(MODELS)}}}.")


def add_design_option(p) -> None:
    """The ``--design FILE`` option of the commands that evaluate one design."""
    p.add_argument("--design", type=Path, default=None, metavar="FILE",
                   help="design.toml or design.json written by 'ambujax optimize' (default: the "
                        "paper's design)")


def check_out_folder(out) -> None:
    """Refuse, before any compute, an --out that exists and is not a folder or that cannot be
    written (`ambujax.io.check_writable`)."""
    if out is None:
        return
    if Path(out).exists() and not Path(out).is_dir():
        raise ValueError(f"--out {out} is a file, not a folder; give a folder for the results.")
    from ..io import check_writable

    check_writable(out)


def jsonable(obj):
    from ..io import to_jsonable

    return to_jsonable(obj)


# ----------------------------------------------------------------------------------------------
# Numbers in the text outputs


def shown(value, unit="", sign=False):
    """``(number, unit)`` of a text output: `ambujax.report.fmt.shown` (4 significant figures,
    lengths in m shown in mm, the rest in SI; ``—`` for a non-finite value), and for the
    command line's tables also None as ``-``, booleans as ``yes`` / ``NO``, integers whole,
    and, where `sign`, the sign always written (margins). The JSON keeps SI with the unit
    named."""
    import numbers

    import numpy as np

    from ..report import fmt

    if value is None:
        return "-", fmt.shown(0.0, unit)[1]
    if isinstance(value, (bool, np.bool_)):
        return ("yes" if value else "NO"), unit
    if isinstance(value, (numbers.Integral, np.integer)) and unit != "m":
        return str(int(value)), unit
    num, unit = fmt.shown(float(value), unit)
    if sign and float(value) >= 0:
        num = "+" + num
    return num, unit


def quantity(value, unit="", sign=False) -> str:
    """`shown` as one string, ``"12.35 mm"`` (the number alone without a unit)."""
    num, unit = shown(value, unit, sign)
    return f"{num} {unit}" if unit and num != "-" else num


# ----------------------------------------------------------------------------------------------
# Status lines and progress bars (stderr; `Progress` lives in `ambujax.io.progress`, which the
# library's long loops use too)


def status(command: str, message: str, stream=None) -> None:
    """One status line on stderr, ``ambujax COMMAND: message``, flushed (through tqdm's writer,
    so that it does not tear a progress bar on a terminal)."""
    from tqdm import tqdm

    tqdm.write(f"ambujax {command}: {message}", file=stream or sys.stderr)
    (stream or sys.stderr).flush()


@contextlib.contextmanager
def slow_phase(command: str, message: str, after: float = 2.0, stream=None):
    """Run the body; if it is still running after `after` s, say `message` on stderr, and when it
    ends, how long it took. Quick phases say nothing."""
    t0 = time.perf_counter()
    said = threading.Event()

    def say():
        said.set()
        status(command, message, stream)

    timer = threading.Timer(after, say)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
    if said.is_set():
        status(command, f"  done in {time.perf_counter() - t0:.4g} s", stream)


@contextlib.contextmanager
def timed_phase(command: str, message: str, stream=None):
    """Say `message` on stderr, run the body, then say how long it took."""
    status(command, message, stream)
    t0 = time.perf_counter()
    yield
    status(command, f"  done in {time.perf_counter() - t0:.4g} s", stream)
