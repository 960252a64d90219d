"""The size of a request against this machine: one check, before any work starts.

Everything that allocates in proportion to what it was asked for (rows of a vector env, samples of a
profile or a recording, steps and runs of a simulation, particles, planned runs of a sweep) first
estimates the bytes it will need -- generously, from the sizes of its arrays -- and calls
:func:`check_memory`, which refuses a request larger than this machine's memory with one
:class:`RequestTooLarge` line (a ``ValueError``) stating the size and the limit. The formulas of the
estimators, experiments and sweeps are in :mod:`estimators.core.limits`; this module holds the machine's
limit and the check, so that every layer refuses the same way.
"""

from __future__ import annotations

import functools
import math
import os
from .errors import VehicleEstimationError

__all__ = ["RequestTooLarge", "memory_limit", "check_memory", "format_bytes"]


class RequestTooLarge(VehicleEstimationError):
    """A request whose estimated size exceeds what this machine can hold: the message states both."""


def _cgroup_limit() -> int | None:
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as fh:
                text = fh.read().strip()
        except OSError:
            continue
        if text.isdigit():
            return int(text)
    return None


@functools.lru_cache(maxsize=1)
def memory_limit() -> int | None:
    """Bytes of memory this process may use: the physical memory, or the control group's limit where it is
    smaller; ``None`` where the OS says neither (the check is then skipped)."""
    try:
        phys = int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        phys = None
    cg = _cgroup_limit()
    sizes = [s for s in (phys, cg) if s]
    return min(sizes) if sizes else None


def format_bytes(n: float) -> str:
    """``3.2e+10`` -> ``"32 GB"`` (decimal units, three significant digits)."""
    if not math.isfinite(n):
        return "an unbounded amount"
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def check_memory(n_bytes: float, what: str, remedy: str = "") -> None:
    """Refuse ``what`` (e.g. ``"a 1e+11-step four-wheel run"``) when its estimated ``n_bytes`` exceed this
    machine's memory: :class:`RequestTooLarge` saying how much it needs and how much there is."""
    limit = memory_limit()
    if limit is None:
        return
    if not (n_bytes <= limit):     # NaN and inf refused too
        tail = f"; {remedy}" if remedy else ""
        size = f"about {format_bytes(n_bytes)}" if math.isfinite(n_bytes) else "an unbounded amount"
        raise RequestTooLarge(f"{what} needs {size} of memory, more than this machine's {format_bytes(limit)}{tail}")
