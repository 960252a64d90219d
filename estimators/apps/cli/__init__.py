"""The ``vehicle-estimation`` command line.

Each subcommand lives in its own module of this package and exposes
``add_parser(subparsers)``, which registers an ``argparse`` sub-parser and sets
``func`` (a callable taking the parsed ``argparse.Namespace`` and returning an
exit status) as its default.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: subcommand modules, in the order ``--help`` lists them
SUBCOMMANDS = ("run", "estimate", "reproduce", "calibrate", "mismatch", "sweep", "report", "bench", "profiles",
               "rl-bench", "compile")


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
    for name in SUBCOMMANDS:
        importlib.import_module(f"{__name__}.{name.replace('-', '_')}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:       # a usage error (status 2, its line already printed); --help exits 0
        if exc.code == 2:
            return 2
        raise
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    args.command_line = list(sys.argv[1:] if argv is None else argv)   # for the stamp of --markdown files
    if getattr(args, "markdown", None):     # the code that runs is the checkout's now, not when the run ends
        from .common import git_revision

        args.revision = git_revision()
    return int(args.func(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
