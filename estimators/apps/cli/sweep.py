"""``vehicle-estimation sweep``: every run of a TOML sweep spec, batched, into a Parquet dataset.

Example::

    vehicle-estimation sweep examples/sweep.toml --out out/sweep            # local process pool
    vehicle-estimation sweep spec.toml --out out/s --executor ray           # a local Ray instance
    vehicle-estimation sweep spec.toml --out /shared/s --executor ray --ray-address auto   # a Ray cluster
    vehicle-estimation sweep spec.toml --out out/s --resume                 # finish an interrupted sweep

Runs that share model, profile, duration, sensor and estimator settings are
grouped into batches (at most the spec's batch_size runs); one batched estimator
and one native vector env run a batch, each run with its own vehicle, seed,
prior and noise; results do not depend on --workers, --executor or the batch
size. Each finished batch is written atomically to DIR/runs/ (one row per run
and estimator); DIR/sweep.json holds the spec, the version and the run count.
A run that raises becomes a row with its error text; the exit status is 1 and
the last line says how many runs failed. A spec error exits with status 2 and
one line naming the key, before any run and without creating output. Progress
(runs done, runs/s, ETA) goes to stderr; --quiet turns it off.
"""

from __future__ import annotations

import argparse
import sys

from .common import fail


def add_parser(sub) -> None:
    p = sub.add_parser("sweep", help="run a scenario sweep (TOML spec) into a Parquet dataset",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", metavar="SPEC", help="the sweep spec (.toml); keys: see the README")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (must not hold another sweep)")
    p.add_argument("--workers", default=None, metavar="N",
                   help="worker processes, one compiled-kernel thread each (local; 1: this process on every "
                        "thread) or CPUs of the Ray instance started here (default: local chooses processes or "
                        "this process on every thread, whichever is faster for the spec, and says which; Ray: the "
                        "number of cores)")
    p.add_argument("--executor", default="local", metavar="local|ray",
                   help="local (a process pool, the default) or ray (Ray tasks; pip install '.[ray]')")
    p.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="an existing Ray cluster (e.g. auto inside `ray job submit`); default: start a local "
                        "instance")
    p.add_argument("--resume", action="store_true", help="skip the batches already written to DIR")
    p.add_argument("--batch-size", default=None, metavar="N",
                   help="at most N runs per batch (default: the spec's batch_size, 256)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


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
    from estimators.apps.sweep import SpecError, SweepError, load_spec, run_sweep
    from estimators.apps.sweep.execute import WorkerDied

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
