"""``vehicle-estimation compile``: compile the estimators' numba kernels ahead of time, into the kernel cache.

The first compiled estimate of a process otherwise compiles its kernel (seconds to tens of seconds, once per
set of sources: the kernels are cached). Run this when building a container image, on a fresh cluster node
(before Ray workers start) or in CI, and every later process reads the kernels from the cache.

The cache folder is ``$VEHICLE_ESTIMATION_CACHE/kernels/``, by default
``$XDG_CACHE_HOME/vehicle-estimation/kernels/`` or ``~/.cache/vehicle-estimation/kernels/`` (under
``$NUMBA_CACHE_DIR/vehicle-estimation/`` when only numba's variable is set), one subfolder per package
version and set of kernel sources. One line per kernel: compiled (with its wall and CPU time) or already in
the cache. Exits 1 when the cache folder cannot be written (the kernels compiled, but nothing was kept).

Examples::

    vehicle-estimation compile                       # every built-in estimator's kernels
    vehicle-estimation compile --estimator dukf      # only what dukf (and dukf-paper) use
"""

from __future__ import annotations

import argparse
import sys
import time

from .common import UsageError, fail


def add_parser(sub) -> None:
    p = sub.add_parser("compile", help="compile the estimators' kernels ahead of time (for images, nodes, CI)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--estimator", nargs="+", metavar="NAME", default=None,
                   help="compile only the kernels these estimators use (default: every estimator with kernels)")
    p.set_defaults(func=main)


def _names(args) -> list[str] | None:
    from estimators.kernels import AVAILABLE, IMPORT_ERROR
    from estimators.core.registry import available, get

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
    from estimators.kernels.cache import cache_state, kernel_cache_dir
    from estimators.kernels.warm import kernel_table, warm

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
