"""`graspmap` command line: parses arguments and hands over to one command module.

Only this module prints errors or chooses exit codes: known failures are one line on stderr and
exit status 2 (1 for an unexpected crash); `--debug` shows the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from app.errors import KNOWN_ERRORS

# Subcommand modules under app.commands, in the order `--help` lists them.
COMMANDS: tuple[str, ...] = (
    "demo", "live", "replay", "simulate", "view", "map", "evaluate", "bench",
)


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every available subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="graspmap",
        description="Probabilistic volumetric maps of objects explored by hand (Polhemus Liberty).",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logs")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"app.commands.{name}")
        except ModuleNotFoundError as err:
            if err.name == f"app.commands.{name}":
                continue  # not built yet
            raise
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `graspmap` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.debug else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        return int(args.run(args) or 0)
    except KNOWN_ERRORS as err:
        if args.debug:
            raise
        print(f"graspmap {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"graspmap {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
