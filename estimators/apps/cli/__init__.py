"""The ``vehicle-estimation`` command line.

:data:`COMMANDS` is the table of subcommands: for each, the ``"module:function"`` that adds its ``argparse``
sub-parser (a light module: argparse and constants, its docstring the ``--help`` description; they live in
:mod:`estimators.apps.cli.parsers`) and the ``"module:function"`` that runs it (takes the parsed
``argparse.Namespace``, returns an exit status). A handler's module imports what it uses at its top and is
imported only when its subcommand runs, so ``vehicle-estimation --help`` imports no estimation library.
A sub-parser can name another handler (``profiles record``) by setting the default ``handler``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .common import git_revision

#: subcommand -> ("module:function" adding its sub-parser, "module:function" running it), in --help's order
COMMANDS = {
    "run": ("estimators.apps.cli.parsers.run:add_parser", "estimators.apps.cli.run:main"),
    "estimate": ("estimators.apps.cli.parsers.estimate:add_parser", "estimators.apps.cli.estimate:main"),
    "reproduce": ("estimators.apps.cli.parsers.reproduce:add_parser", "estimators.apps.cli.reproduce:main"),
    "calibrate": ("estimators.apps.cli.parsers.calibrate:add_parser", "estimators.apps.cli.calibrate:main"),
    "mismatch": ("estimators.apps.cli.parsers.mismatch:add_parser", "estimators.apps.cli.mismatch:main"),
    "sweep": ("estimators.apps.cli.parsers.sweep:add_parser", "estimators.apps.cli.sweep:main"),
    "report": ("estimators.apps.cli.parsers.report:add_parser", "estimators.apps.cli.report:main"),
    "bench": ("estimators.apps.cli.parsers.bench:add_parser", "estimators.apps.cli.bench:main"),
    "profiles": ("estimators.apps.cli.parsers.profiles:add_parser", "estimators.apps.cli.profiles:list_main"),
    "rl-bench": ("estimators.apps.cli.parsers.rl_bench:add_parser", "estimators.apps.cli.rl_bench:main"),
    "compile": ("estimators.apps.cli.parsers.compile:add_parser", "estimators.apps.cli.compile:main"),
}


def resolve(target: str):
    """The object a ``"module:function"`` string names (its module imported now)."""
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


class Parser(argparse.ArgumentParser):
    """argparse's parser whose usage errors (a value of the wrong type, an unknown or a missing option) are
    ONE line on stderr and exit status 2, like every other error of the commands; ``--help`` is unchanged.
    Sub-parsers are of this class too (``add_subparsers`` builds them with the parser's own class)."""

    def error(self, message: str):
        text = " ".join(str(message).split())
        self.exit(2, f"{self.prog}: error: {text}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="vehicle-estimation",
        description="Online dual state and parameter estimation of road vehicles.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (add_parser, handler) in COMMANDS.items():
        resolve(add_parser)(sub)
        sub.choices[name].set_defaults(handler=handler)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:       # a usage error (status 2, its line already printed); --help exits 0
        if exc.code == 2:
            return 2
        raise
    if not getattr(args, "handler", None):
        parser.print_help()
        return 0
    args.command_line = list(sys.argv[1:] if argv is None else argv)   # for the stamp of --markdown files
    if getattr(args, "markdown", None):     # the code that runs is the checkout's now, not when the run ends
        args.revision = git_revision()
    return int(resolve(args.handler)(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
