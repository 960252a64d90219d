"""``vehicle-estimation report``: the summary and figures of a sweep directory.

What the command does; its arguments, defaults and ``--help`` text are in
:mod:`estimators.apps.cli.parsers.report`.
"""

from __future__ import annotations

import argparse
import sys

from estimators.apps.sweep.report import ReportError, make_report


def main(args: argparse.Namespace) -> int:
    try:
        res = make_report(args.dir)
    except ReportError as exc:
        print(f"vehicle-estimation report: error: {exc}", file=sys.stderr)
        return 2
    print(res["markdown"])
    print("\nwritten: " + ", ".join(str(p) for p in res["files"]), file=sys.stderr)
    return 0
