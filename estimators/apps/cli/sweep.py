"""``vehicle-estimation sweep``: every run of a TOML sweep spec, batched, into a Parquet dataset.

What the command does; its arguments, defaults and ``--help`` text are in
:mod:`estimators.apps.cli.parsers.sweep`.
"""

from __future__ import annotations

import argparse
import sys

from estimators.apps.sweep import SpecError, SweepError, load_spec, run_sweep
from estimators.apps.sweep.execute import WorkerDied

from .common import fail


def _fail(msg) -> int:
    return fail("sweep", msg)


def _positive_int(text, option: str):
    if text is None:
        return None
    try:
        v = int(text)
    except ValueError:
        raise ValueError(f"{option} must be a positive integer, got {text!r}") from None
    if v < 1:
        raise ValueError(f"{option} must be a positive integer, got {text!r}")
    return v


def main(args: argparse.Namespace) -> int:
    try:
        workers = _positive_int(args.workers, "--workers")
        batch_size = _positive_int(args.batch_size, "--batch-size")
    except ValueError as exc:
        return _fail(str(exc))
    try:
        spec = load_spec(args.spec)
    except SpecError as exc:
        return _fail(str(exc))

    try:
        outcome = run_sweep(spec, args.out, workers=workers, executor=args.executor,
                            ray_address=args.ray_address, resume=args.resume, quiet=args.quiet,
                            batch_size=batch_size)
    except SweepError as exc:
        return _fail(str(exc))
    except WorkerDied as exc:
        print(f"vehicle-estimation sweep: {exc}; the finished batches are in {args.out}/runs; rerun with "
              "--resume to finish", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"vehicle-estimation sweep: interrupted; the finished batches are in {args.out}/runs; "
              "rerun with --resume to finish", file=sys.stderr)
        return 130
    done = outcome.total
    rate = outcome.ran / outcome.wall_time_s if outcome.wall_time_s > 0 else float("nan")
    print(f"sweep {spec.name}: {outcome.ran} runs in {outcome.wall_time_s:.1f} s ({rate:.1f} runs/s, "
          f"{outcome.tasks} batches)" + (f", {outcome.skipped} already done" if outcome.skipped else "")
          + f"; results in {outcome.out / 'runs'}")
    if outcome.failed:
        print(f"{outcome.failed} of {done} runs failed (their rows carry the error text)")
        return 1
    print(f"all {done} runs succeeded")
    return 0
