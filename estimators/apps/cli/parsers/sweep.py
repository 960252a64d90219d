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
