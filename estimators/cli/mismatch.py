"""``vehicle-estimation mismatch``: the four-wheel experiment on plants that differ from the estimators' model.

Magic-Formula tyres at two steering levels, CA told 10 % wrong (with and without
its uncertainty), slip inputs measured with noise; for each estimator the bias,
the reported std, the fraction of runs with |error| > 3 std and the fraction
flagged by health, plus the Cramér-Rao bounds that show what identifies m.
Writes ``mismatch.md``, ``mismatch.csv`` and ``mismatch.png`` to ``--out``.
``reproduce --mismatch`` runs the same inside the full report (tidy rows under
table ``mismatch`` in ``tables.csv``).
"""

from __future__ import annotations

import argparse
import sys


def add_parser(sub) -> None:
    p = sub.add_parser("mismatch", help="the four-wheel experiment where the plant is not the model",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results", metavar="DIR", help="output directory (default results)")
    p.add_argument("--seeds", type=int, default=10, help="noise realisations per condition (default 10)")
    p.add_argument("--duration", type=float, default=60.0, help="seconds per run (default 60)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--estimators", default=None, metavar="A,B", help="estimators (default all five built-ins)")
    p.add_argument("--quick", action="store_true", help="3 seeds, 20 s, for a smoke run")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import estimators
    from estimators.experiments import mismatch

    names = mismatch.ESTIMATORS if args.estimators is None else tuple(
        s.strip() for s in args.estimators.split(",") if s.strip())
    bad = [n for n in names if n not in estimators.available()]
    if bad or not names:
        print(f"vehicle-estimation mismatch: --estimators: unknown estimator {', '.join(bad) or '(empty)'}; "
              f"available: {', '.join(estimators.available())}", file=sys.stderr)
        return 2
    for opt, v in (("--seeds", args.seeds), ("--jobs", args.jobs)):
        if v < 1:
            print(f"vehicle-estimation mismatch: {opt} must be >= 1, got {v}", file=sys.stderr)
            return 2
    if not args.duration > 0:
        print(f"vehicle-estimation mismatch: --duration must be > 0, got {args.duration}", file=sys.stderr)
        return 2
    seeds, duration = (3, 20.0) if args.quick else (args.seeds, args.duration)
    rows = mismatch.run_mismatch(names, seeds, duration, jobs=args.jobs)
    ident = mismatch.identifiability_rows(duration)
    ident_filter = mismatch.identifiability_filter(seeds, duration)
    paths = mismatch.write_mismatch(rows, args.out, ident, ident_filter)
    print(mismatch.markdown(rows, ident, ident_filter))
    print("written: " + ", ".join(paths.values()), file=sys.stderr)
    return 0
