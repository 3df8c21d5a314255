"""The ``facts`` command line: one subcommand per module in :mod:`facts.commands`.

Errors a user can cause (:class:`~facts.toolkit.errors.FactsError`) print one line and exit
with status 1; ``--debug`` shows the traceback instead. Ctrl-C exits with 130 (a training
run stopped by SIGTERM, once it saved its checkpoint, with 143), a closed output pipe with 141.

Before a command runs, every path it was given is checked: an input that is a FIFO, device
or socket is refused (reading one would block or never end), an output that is one is
refused (it would be replaced by a regular file), and the command runs with its input files
protected (:func:`facts.toolkit.atomic.protect_inputs`), so an output that names one of its
inputs is refused instead of replacing it. Outputs are the path options in :data:`OUTPUTS`.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import signal
import sys
import traceback
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from facts import __version__
from facts import commands as _commands
from facts.toolkit.atomic import check_replaceable, protect_inputs
from facts.toolkit.errors import FactsError
from facts.toolkit.input_files import file_kind

#: The destinations of path options that name what a command writes (all others are read).
OUTPUTS = frozenset({"output", "out", "png_strip", "record"})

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
        p.set_defaults(_run=mod.run, _paths=_path_options(p))
    return parser


def _path_options(p: argparse.ArgumentParser) -> tuple[tuple[str, str], ...]:
    """(dest, how messages name it) of each path option of a subcommand."""
    found = []
    for action in p._actions:
        if action.type is Path:
            if action.option_strings:
                role = action.option_strings[-1]
            elif action.metavar is None:
                role = action.dest
            else:  # "AUDIO ANIMATION" names two paths: call either an input
                role = action.metavar if " " not in str(action.metavar) else "input"
            found.append((action.dest, role))
    return tuple(found)


@contextmanager
def _checked_paths(args: argparse.Namespace) -> Iterator[None]:
    """Check the command's paths and protect its inputs for the block (see the module doc)."""
    inputs: dict[Path, str] = {}
    outputs: list[Path] = []
    for dest, role in getattr(args, "_paths", ()):
        value = getattr(args, dest, None)
        for path in value if isinstance(value, list) else [value]:
            if isinstance(path, Path) and dest in OUTPUTS:
                outputs.append(path)
            elif isinstance(path, Path):
                inputs.setdefault(path, role)
    for path in inputs:
        kind = file_kind(path)
        if kind not in (None, "a regular file", "a folder"):
            raise FactsError(f"{path}: is {kind}, not a file (facts reads regular files only)")
    with protect_inputs(inputs):
        for path in outputs:
            check_replaceable(path)
        yield


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        with _checked_paths(args):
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
    except KeyboardInterrupt as e:
        # Training turns SIGTERM into an interrupt that carries its number and says so
        # (facts.train.trainer.Interrupted); Python's own Ctrl-C says nothing.
        print(f"facts {args.command}: {str(e) or 'interrupted'}", file=sys.stderr)
        return 128 + int(getattr(e, "signum", signal.SIGINT))


if __name__ == "__main__":
    raise SystemExit(main())
