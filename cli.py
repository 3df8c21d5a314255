"""The ``facts`` command line: one subcommand per module in :mod:`facts.commands`.

Errors a user can cause (:class:`~facts.toolkit.errors.FactsError`) print one line and exit
with status 1; ``--debug`` shows the traceback instead. Ctrl-C exits with 130, a closed
output pipe with 141.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
import traceback
from collections.abc import Sequence

from facts import __version__
from facts import commands as _commands
from facts.toolkit.errors import FactsError

EPILOG = """\
examples:
  facts info take.csv                       what a file holds, and its problems
  facts convert take.csv take.npz --fps 60  any format to any other
  facts <command> --help                    each command's options, with an example
"""


def _command_modules() -> list:
    mods = []
    for info in sorted(pkgutil.iter_modules(_commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        mods.append(importlib.import_module(f"facts.commands.{info.name}"))
    return mods


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every discovered subcommand."""
    parser = argparse.ArgumentParser(
        prog="facts",
        description="FACTS: facial animation style transfer that keeps lip-sync.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"facts {__version__}")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in _command_modules():
        p = sub.add_parser(
            mod.NAME,
            help=mod.HELP,
            description=getattr(mod, "DESCRIPTION", mod.HELP),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show full tracebacks on errors")
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except FactsError as e:
        if args.debug:
            traceback.print_exc()
        print(f"facts {args.command}: error: {e}", file=sys.stderr)
        return 1
    except BrokenPipeError:
        # `facts info x | head` closed our stdout: stop quietly, as other Unix tools do.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except KeyboardInterrupt:
        print(f"facts {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
