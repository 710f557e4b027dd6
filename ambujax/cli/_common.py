"""What the subcommands share: argument types, exit codes, the --out check, JSON output, the
number format of the text outputs (`shown`, after `ambujax.report.fmt`), and the status lines and progress bars on
stderr (`status`, `slow_phase`, `Progress`)."""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import threading
import time
from pathlib import Path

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
    """Refuse an --out that exists and is not a folder, before any compute."""
    if out is not None and Path(out).exists() and not Path(out).is_dir():
        raise ValueError(f"--out {out} is a file, not a folder; give a folder for the results.")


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
# Status lines and progress bars (stderr)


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


class Progress:
    """Progress of a counted loop on stderr: a tqdm bar on a terminal; else plain lines (no
    carriage returns), one at the first step, every `every` steps (default: a tenth of the run,
    at most 10), whenever `every_s` s have passed since the last one, on every step `update`
    marks as `notable`, and a last line from `close`.

    `update(n, text)`: step `n` (1-based, of `total`) is done; `text` describes it."""

    def __init__(self, total: int, desc: str, stream=None, unit: str = "it", every=None,
                 every_s: float = 60.0, tty=None):
        self.total, self.desc = int(total), desc
        self.stream = sys.stderr if stream is None else stream
        self.tty = (hasattr(self.stream, "isatty") and self.stream.isatty()) if tty is None \
            else tty
        self.every = max(1, int(every if every is not None else min(10, math.ceil(total / 10))))
        self.every_s, self.unit = every_s, unit
        self.bar = None
        self.last = None  # (n, text) of the last step
        self.said = None  # the step of the last plain line
        self.t0 = self.t_said = time.perf_counter()

    def update(self, n: int, text: str = "", notable: bool = False) -> None:
        now = time.perf_counter()
        if self.tty:
            if self.bar is None:
                from tqdm import tqdm

                self.bar = tqdm(total=self.total, initial=n - 1, desc=self.desc,
                                file=self.stream, unit=self.unit, dynamic_ncols=True,
                                leave=True)
            self.bar.set_postfix_str(text, refresh=False)
            self.bar.update(n - self.bar.n)
        elif (self.said is None or n % self.every == 0 or n == self.total or notable
              or now - self.t_said >= self.every_s):
            print(self._line(n, text), file=self.stream, flush=True)
            self.said, self.t_said = n, now
        self.last = (n, text)

    def _line(self, n, text):
        return f"{self.desc}: {n}/{self.total} {self.unit}  {text}".rstrip()

    def close(self, summary: str | None = None) -> None:
        """End the bar (a terminal) or give the last step's line if it was not given; then
        `summary` (if any) with the time taken."""
        if self.bar is not None:
            self.bar.close()
        elif self.last is not None and self.said != self.last[0]:
            print(self._line(*self.last), file=self.stream, flush=True)
        if summary:
            print(f"{self.desc}: {summary} in {time.perf_counter() - self.t0:.4g} s",
                  file=self.stream, flush=True)
