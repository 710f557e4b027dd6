"""The ``ambujax`` command line: one module per subcommand, each adding its parser
(``add_parser(subparsers)``) and handling its arguments (``run(args) -> exit code``).

Speeds are given in km/h at the command line (m/s in the Python API). Every subcommand rejects
unknown options with a message naming them. Exit codes: 0 done, `EXIT_BAD_INPUT` (2) for input
the library refused (one line on stderr naming the option or field, the value and the fix, before
anything is computed), `EXIT_FAILED_RIDE` (3) when a simulated ride failed. The command line
runs in float64 (`ambujax.use_float64`).

    ambujax simulate --config isolated --controller skyhook --road watt --speed-kmh 20
    ambujax modes --config nonisolated --json
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from ._common import EXIT_BAD_INPUT as EXIT_BAD_INPUT
from ._common import EXIT_FAILED_RIDE as EXIT_FAILED_RIDE

SUBCOMMANDS = ("simulate", "reproduce", "optimize", "modes", "sweep", "sensitivity", "robustness",
               "bench")
"""The subcommands, each a module of this package, in the order ``--help`` lists them."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ambujax",
        description="Active vibration isolation of an ambulance patient compartment.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(f"{__name__}.{name}").add_parser(sub)
    return parser


def main(argv=None) -> int:
    """Run the command line with `argv` (default: ``sys.argv[1:]``); returns the exit code."""
    import warnings

    from .. import use_float64
    from ..io.recorder import RunFolderWarning

    use_float64()
    args = _parser().parse_args(argv)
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
            return args.handler(args)
        except ValueError as e:  # bad input the library rejected: say what to change
            print(f"ambujax {args.command}: error: {e}", file=sys.stderr)
            return EXIT_BAD_INPUT
        except BrokenPipeError:  # the reader closed the pipe (`| head`): stop quietly
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
