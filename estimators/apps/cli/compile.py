"""``vehicle-estimation compile``: compile the estimators' numba kernels ahead of time, into the kernel cache.

What the command does; its arguments, defaults and ``--help`` text are in
:mod:`estimators.apps.cli.parsers.compile`.
"""

from __future__ import annotations

import argparse
import sys
import time

from estimators.core.registry import available, get
from estimators.kernels import AVAILABLE, IMPORT_ERROR
from estimators.kernels.cache import cache_state, kernel_cache_dir
from estimators.kernels.warm import kernel_table, warm

from .common import UsageError, fail


def _names(args) -> list[str] | None:
    if not AVAILABLE:
        raise UsageError(f"numba is not installed ({IMPORT_ERROR}): there is nothing to compile")
    if args.estimator is None:
        return None
    valid = available()
    bad = [n for n in args.estimator if n not in valid]
    if bad:
        raise UsageError(f"--estimator: unknown estimator {', '.join(map(repr, bad))}; valid: {', '.join(valid)}")
    plain = [n for n in args.estimator if not getattr(get(n), "compiled_kernels", ())]
    if plain:
        raise UsageError(f"--estimator: {', '.join(map(repr, plain))} has no compiled kernels (numpy only)")
    return list(dict.fromkeys(args.estimator))


def main(args: argparse.Namespace) -> int:
    try:
        names = _names(args)
    except UsageError as exc:
        return fail("compile", exc)

    table = kernel_table(names)
    width = max(len(k.rpartition(":")[2]) for k in table)
    users = max(len(", ".join(v)) for v in table.values())
    print(f"kernel cache: {kernel_cache_dir()}", flush=True)

    def line(r) -> None:
        what = (f"compiled in {r.wall_s:.1f} s (CPU {r.cpu_s:.1f} s)" if r.how == "compiled" else
                "in the cache" if r.how == "cached" else "not called by the drive (compiles on first use)")
        print(f"  {r.name:<{width}}  {', '.join(r.estimators):<{users}}  {what}", flush=True)

    t0, c0 = time.perf_counter(), time.process_time()
    reports = warm(names, progress=line)
    n_new = sum(r.how == "compiled" for r in reports)
    state = cache_state()
    if state["read_only"]:
        print(f"vehicle-estimation compile: the kernels compiled but the cache folder cannot be written "
              f"({state['error']}); set VEHICLE_ESTIMATION_CACHE to a writable folder", file=sys.stderr)
        return 1
    print(f"{len(reports)} kernels ready ({n_new} compiled, {len(reports) - n_new} already cached) in "
          f"{time.perf_counter() - t0:.1f} s (CPU {time.process_time() - c0:.1f} s)")
    return 0
