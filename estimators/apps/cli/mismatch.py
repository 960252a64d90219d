"""``vehicle-estimation mismatch``: the four-wheel experiment on plants that differ from the estimators' model.

What the command does; its arguments, defaults and ``--help`` text are in
:mod:`estimators.apps.cli.parsers.mismatch`.
"""

from __future__ import annotations

import argparse
import math
import sys

import estimators
from estimators.apps.experiments import mismatch
from estimators.apps.experiments.mismatch import conditions
from estimators.core.limits import batch_bytes, particles_of, steps_of
from vehicle_env.models import DEFAULT_DT

from .common import UsageError, check_duration, check_fits, fail, writable_dir


def _check_size(names, seeds: int, duration: float, jobs: int) -> None:
    """Each condition is one batch of ``seeds`` runs, ``jobs`` of them at a time (at most one per condition)."""
    steps = steps_of(duration, DEFAULT_DT["four-wheel"])
    particles = max(particles_of(n) for n in names)
    parallel = min(jobs, len(conditions()))
    # blame the option furthest above its default (10 seeds of 60 s)
    opt, val = ("--duration", f"{duration:g}") if steps / 6000 >= seeds / 10 else ("--seeds", seeds)
    check_fits(parallel * batch_bytes("four-wheel", steps, seeds, 4, particles), opt, val,
               f"{parallel} job(s) of {seeds} four-wheel runs of {steps:.3g} steps")


def main(args: argparse.Namespace) -> int:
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
