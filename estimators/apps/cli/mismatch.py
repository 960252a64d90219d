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
import math
import sys

from .common import UsageError, check_duration, check_fits, fail, writable_dir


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


def _check_size(names, seeds: int, duration: float, jobs: int) -> None:
    """Each condition is one batch of ``seeds`` runs, ``jobs`` of them at a time (at most one per condition)."""
    from estimators.apps.experiments.mismatch import conditions
    from estimators.core.limits import batch_bytes, particles_of, steps_of
    from vehicle_env.models import DEFAULT_DT

    steps = steps_of(duration, DEFAULT_DT["four-wheel"])
    particles = max(particles_of(n) for n in names)
    parallel = min(jobs, len(conditions()))
    # blame the option furthest above its default (10 seeds of 60 s)
    opt, val = ("--duration", f"{duration:g}") if steps / 6000 >= seeds / 10 else ("--seeds", seeds)
    check_fits(parallel * batch_bytes("four-wheel", steps, seeds, 4, particles), opt, val,
               f"{parallel} job(s) of {seeds} four-wheel runs of {steps:.3g} steps")


def main(args: argparse.Namespace) -> int:
    import estimators
    from estimators.apps.experiments import mismatch

    names = mismatch.ESTIMATORS if args.estimators is None else tuple(
        s.strip() for s in args.estimators.split(",") if s.strip())
    bad = [n for n in names if n not in estimators.available()]
    if bad or not names:
        print(f"vehicle-estimation mismatch: error: --estimators: unknown estimator {', '.join(bad) or '(empty)'}; "
              f"available: {', '.join(estimators.available())}", file=sys.stderr)
        return 2
    for opt, v in (("--seeds", args.seeds), ("--jobs", args.jobs)):
        if v < 1:
            print(f"vehicle-estimation mismatch: error: {opt} must be >= 1, got {v}", file=sys.stderr)
            return 2
    if not (math.isfinite(args.duration) and args.duration > 0):
        print(f"vehicle-estimation mismatch: error: --duration must be a positive number of seconds, got "
              f"{args.duration}", file=sys.stderr)
        return 2
    seeds, duration = (3, 20.0) if args.quick else (args.seeds, args.duration)
    try:
        check_duration(duration, "--duration", 0.01, "one step of the four-wheel model")
        writable_dir(args.out, "--out")
        _check_size(names, seeds, duration, args.jobs)
    except UsageError as exc:
        return fail("mismatch", exc)
    rows = mismatch.run_mismatch(names, seeds, duration, jobs=args.jobs)
    ident = mismatch.identifiability_rows(duration)
    ident_filter = mismatch.identifiability_filter(seeds, duration)
    paths = mismatch.write_mismatch(rows, args.out, ident, ident_filter)
    print(mismatch.markdown(rows, ident, ident_filter))
    print("written: " + ", ".join(paths.values()), file=sys.stderr)
    return 0
