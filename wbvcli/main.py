"""`wbv` entry point: sub-commands are registered by the modules listed in COMMANDS.

Each command module defines ``add_parser(subparsers)`` (returning its parser, whose default
``func`` takes the parsed args and returns an exit status). User-input errors
(any exception class with ``user_error = True``, see :mod:`wbvcli.errors`) become one line on
stderr and exit status 2; no traceback for a user's mistake. Signals held since the program's
first line (:mod:`lab.early_signals`) are released before the command runs, unless the command
takes them over (``set_defaults(takes_signals=True)``: ``wbv sweep``).
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from lab import early_signals
from lab.version import VERSION
from tomlfields import printable
from wbvcli.errors import is_user_error

#: modules that contribute sub-commands, imported lazily so a broken optional part cannot break
#: the others.
COMMANDS = (
    "wbvcli.exposure_cmd",
    "wbvcli.model_cmd",
    "wbvcli.sim_rig_cmd",
    "wbvcli.sweep_cmd",
    "wbvcli.fit_cmd",
    "wbvcli.replay_cmd",
    "wbvcli.view_cmd",
    "wbvcli.report_cmd",
    "wbvcli.export_cmd",
)


class OneLineParser(argparse.ArgumentParser):
    """argparse with the project's one-line errors: ``wbv: error: sweep: <what> (see wbv sweep
    --help)``, exit status 2, instead of a usage block and a second line. Subcommand parsers
    inherit the class, so each error names its own (sub)command."""

    def error(self, message: str):
        where = self.prog.removeprefix("wbv").strip()
        self.exit(2, printable(f"wbv: error: {where + ': ' if where else ''}{message} "
                               f"(see {self.prog} --help)") + "\n")


def _modules_for(argv: list[str]) -> tuple[str, ...]:
    """The command modules to import for ``argv``: only the chosen command's when its module
    follows the naming ``wbvcli.<command>_cmd`` (``sim-rig`` -> ``wbvcli.sim_rig_cmd``), so
    ``wbv model ...`` does not pay for importing the sweep's machinery; else all of them
    (``wbv --help``, an unknown command: every command is listed)."""
    first = next((a for a in argv if not a.startswith("-")), None)
    if first is not None:
        guess = f"wbvcli.{first.replace('-', '_')}_cmd"
        if guess in COMMANDS:
            return (guess,)
    return COMMANDS


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The ``wbv`` parser; with ``argv``, only the chosen command's module is imported."""
    parser = OneLineParser(prog="wbv", description="Whole-body-vibration experiment runner")
    parser.add_argument("--version", action="version", version=f"wbv {VERSION}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in (COMMANDS if argv is None else _modules_for(argv)):
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # a command whose module is not there yet
            if exc.name == name:
                continue
            raise
        module.add_parser(sub)
    return parser


def _chosen_parser(parser: argparse.ArgumentParser,
                   args: argparse.Namespace) -> argparse.ArgumentParser:
    """The innermost (sub)command parser the arguments chose (``wbv model response``...)."""
    while True:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        chosen = next((a.choices.get(getattr(args, a.dest, None)) for a in subs
                       if getattr(args, a.dest, None) in a.choices), None)
        if chosen is None:
            return parser
        parser = chosen


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args, extra = parser.parse_known_args(argv)
    if extra:       # the subcommand's own usage, not the top-level one
        _chosen_parser(parser, args).error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        if not getattr(args, "takes_signals", False):
            early_signals.release()   # held since the program's first line (wbvcli.entry)
        status = args.func(args)
    except BrokenPipeError:
        # the reader of our stdout went away (`wbv model response ... | head`): not an error of
        # ours; point stdout at /dev/null so the interpreter's final flush stays quiet
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except Exception as exc:  # noqa: BLE001 - only user errors are caught, the rest re-raised
        if not is_user_error(exc):
            raise
        print(printable(f"wbv: error: {' '.join(str(exc).split())}"), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("wbv: interrupted", file=sys.stderr)
        return 130
    return int(status or 0)


if __name__ == "__main__":
    sys.exit(main())
