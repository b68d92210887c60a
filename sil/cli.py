"""``gear-sil``: one command line for the plant studies and the SIL runs.

Each subcommand lives in its own module with ``add_parser(subparsers)``, which registers the
parser and sets ``func`` (taking the parsed namespace, returning the exit status).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from sil.plant import ParameterError

# Modules that each contribute subcommands; listed here so the CLI shape is visible in one place.
COMMAND_MODULES = ("sil.cmd_chaos", "sil.cmd_run", "sil.can_codec")


class CliError(Exception):
    """An error for the user: printed as one line, exit status 2, no traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gear-sil", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.func(args)
    except (ParameterError, CliError) as exc:
        print(f"gear-sil: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("gear-sil: interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(status or 0)
