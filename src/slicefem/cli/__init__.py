"""The ``slicefem`` command line: one module per subcommand.

Each subcommand module defines ``HELP`` (one line), ``EPILOG`` (examples),
``add_args(parser)`` and ``run(args) -> int``. Exit codes: 0 success, 1 a check failed,
2 bad input.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from slicefem._errors import InputError, SlicefemError

__all__ = ["main"]

# Order as shown by ``slicefem --help``; each name is a module of this package.
COMMANDS = (
    "demo",
    "info",
    "phantom",
    "reconstruct",
    "check",
    "improve",
    "simulate",
    "render",
    "bench",
)

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="slicefem",
        description="Finite-element meshes from planar contours: reconstruct, check, "
        "improve, simulate, render.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        mod = importlib.import_module(f"slicefem.cli.{name}")
        p = sub.add_parser(
            name,
            help=mod.HELP,
            description=mod.HELP,
            epilog=getattr(mod, "EPILOG", None),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        mod.add_args(p)
        p.set_defaults(func=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit code."""
    parser = _parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        rc = int(args.func(args))
        sys.stdout.flush()  # a closed pipe fails here, inside the handler below
        return rc
    except (InputError, FileNotFoundError, IsADirectoryError) as err:
        print(f"slicefem {args.command}: error: {err}", file=sys.stderr)  # noqa: T201
        return EXIT_BAD_INPUT
    except SlicefemError as err:
        print(f"slicefem {args.command}: failed: {err}", file=sys.stderr)  # noqa: T201
        return EXIT_FAILED
    except BrokenPipeError:
        # The reader went away (``slicefem check ... | head``): no traceback, and no second
        # BrokenPipeError when the interpreter flushes stdout at exit.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
