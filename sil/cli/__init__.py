"""``gear-sil``: one command line for the plant studies and the SIL runs.

Each subcommand lives in its own module with ``add_parser(subparsers)``, which registers the parser
and sets ``func`` (taking the parsed namespace, returning the exit status); the option groups they
share are in sil.cli.options. A refused value is one line naming the option, the parameter and its
allowed range, and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from sil.errors import ParameterError

#: The subcommand modules, in the order --help lists them.
COMMAND_MODULES = ("sil.cli.chaos", "sil.cli.run", "sil.cli.demo", "sil.cli.faults", "sil.cli.busload")


class CliError(Exception):
    """An error for the user: printed as one line, exit status 2, no traceback."""


def build_parser() -> argparse.ArgumentParser:
    from sil.cli.options import Formatter, register_parser

    parser = argparse.ArgumentParser(
        prog="gear-sil",
        description="SIL rig for chaos control of a gear transmission: plant studies, runs over SocketCAN.",
        formatter_class=Formatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    register_parser(parser)
    return parser


def main(argv: list[str] | None = None) -> None:
    from sil.cli.options import option_for

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.func(args)
    except ParameterError as exc:
        opt = option_for(exc.param)
        print(f"gear-sil: error: {opt + ': ' if opt else ''}{exc}", file=sys.stderr)
        sys.exit(2)
    except CliError as exc:
        print(f"gear-sil: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("gear-sil: interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(status or 0)
