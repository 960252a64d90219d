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


def add_parser(sub) -> None:
    p = sub.add_parser("compile", help="compile the estimators' kernels ahead of time (for images, nodes, CI)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--estimator", nargs="+", metavar="NAME", default=None,
                   help="compile only the kernels these estimators use (default: every estimator with kernels)")
