"""The ``ambujax`` command line: one module per subcommand, each adding its parser
(``add_parser(subparsers)``) and handling its arguments (``run(args) -> exit code``).

Speeds are given in km/h at the command line (m/s in the Python API). Every subcommand rejects
unknown options with a message naming them. Exit codes: 0 done, `EXIT_BAD_INPUT` (2) for input
the library refused (one line on stderr naming the option or field, the value and the fix, before
anything is computed), `EXIT_FAILED_RIDE` (3) when a simulated ride failed. The command line
runs in float64 (`ambujax.use_float64`).

Every subcommand's ``--help`` gives each option's default (`HelpFormatter`). ``--model``
chooses the vehicle (simulate, modes); ``--config`` only ever names a TOML file (optimize,
sweep). A phase that can take more than a few seconds (compiling, the rides of a study, the
optimizer's iterations) says so on stderr: a status line before it and the time it took after,
and a progress bar (tqdm) on a terminal or plain periodic lines when stderr is piped; stdout
holds only the result. Numbers in the text outputs have 4 significant figures and their units
(`_common.shown`; lengths in mm), the JSON SI units with the unit named.

    ambujax simulate --model isolated --controller skyhook --road watt --speed-kmh 20
    ambujax modes --model nonisolated --json
    ambujax optimize --config studies/design.toml --out results/optimize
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


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """argparse's help with each option's default, ``(default: 10.0)``, added where the option
    has one to show: not for flags (``store_true``), nor for a default of None or an empty list
    (the help says what happens then), nor where the help states its default already."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text or action.default in (None, False, [], argparse.SUPPRESS)
                or action.nargs == 0 or not action.option_strings):
            return text
        return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
    """The parser of ``ambujax`` and of each subcommand: `HelpFormatter` unless told otherwise,
    and a refused option said on one line (exit code 2) with where to read the options, instead
    of argparse's usage block."""

    def __init__(self, *args, formatter_class=HelpFormatter, **kwargs):
        super().__init__(*args, formatter_class=formatter_class, **kwargs)

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} ('{self.prog} --help' lists "
                                  "the options)\n")


def _parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="ambujax",
        description="Active vibration isolation of an ambulance patient compartment.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=Parser)
    for name in SUBCOMMANDS:
        importlib.import_module(f"{__name__}.{name}").add_parser(sub)
    return parser


def main(argv=None) -> int:
    """Run the command line with `argv` (default: ``sys.argv[1:]``); returns the exit code."""
    import warnings

    from .. import use_float64
    from ..io.recorder import RunFolderWarning

    use_float64()
    parser = _parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:  # a first try: the commands, rather than an error
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    args = parser.parse_args(argv)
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
