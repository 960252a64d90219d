"""How a local sweep uses the cores: worker processes (one compiled-kernel thread each) or one process whose
compiled kernels run on every core's thread (:func:`choose`, the default ``--workers``).

What a batch costs, measured with ``vehicle-estimation bench`` (part (e)): a part that does not depend on its size
(the vector env's Python per time step, the profile whose seed use is checked, the batch's set-up) and a part per
run (each vehicle's profile, the simulation's arrays, the estimator's kernel, the rows). Processes run every part
in parallel, threads only the kernel's (the simulation and the rows stay on one core), so processes are the faster
whenever every worker gets a batch; one process on all threads is chosen when they would not (one core, a single
run) or when cutting the batches for the workers would take them below the size from which the estimator's
kernel across runs replaces the per-run kernel (several times slower per run).
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import asdict, dataclass
from typing import Iterator, Sequence

from estimators.core.registry import get
from estimators.kernels.runtime import default_backend, numba_module

__all__ = ["Parallelism", "choose", "across_runs_min_batch", "numba_threads"]


@dataclass(frozen=True)
class Parallelism:
    """``mode`` ``"processes"`` (``workers`` processes, ``threads`` = 1 each) or ``"threads"`` (this process, its
    compiled kernels on ``threads`` threads); ``reason`` says why, ``chosen`` whether :func:`choose` picked it."""

    mode: str
    workers: int
    threads: int
    reason: str
    chosen: bool = True

    def line(self) -> str:
        """One line for the user: what runs where, and why."""
        how = "chosen" if self.chosen else "as asked"
        if self.mode == "processes":
            what = f"{self.workers} worker processes, one compiled-kernel thread each"
        else:
            what = f"1 process (this one), compiled kernels on {self.threads} thread{'s' * (self.threads != 1)}"
        return f"{what} ({how}: {self.reason})"

    def as_dict(self) -> dict:
        return asdict(self)


def across_runs_min_batch(estimators: Sequence[str]) -> int | None:
    """The smallest batch from which every compiled estimator of ``estimators`` with a kernel across runs uses
    it (the largest of their minimum batch sizes), ``None`` when none has one or the kernels are off."""
    if default_backend() != "numba":
        return None
    mins = []
    for name in estimators:
        cls = get(name)
        if getattr(cls, "_soa_kernel", None):
            mins.append(int(cls._soa_min_batch))
    return max(mins) if mins else None


def _batches(sizes: Sequence[int], batch_size: int, workers: int) -> list[int]:
    """The batch sizes :func:`~estimators.apps.sweep.plan.plan_tasks` cuts groups of ``sizes`` runs into."""
    total = sum(sizes)
    out = []
    for n in sizes:
        if n <= 0:
            continue
        pieces = min(n, max(math.ceil(n / batch_size), math.ceil(max(workers, 1) * n / total)))
        bounds = [round(i * n / pieces) for i in range(pieces + 1)]
        out += [b - a for a, b in zip(bounds, bounds[1:]) if b > a]
    return out


def choose(group_sizes: Sequence[int], cores: int, batch_size: int, across_min: int | None = None) -> Parallelism:
    """The faster of processes and threads for groups of ``group_sizes`` runs (still to do) on ``cores`` cores, in
    batches of at most ``batch_size`` runs; ``across_min``: :func:`across_runs_min_batch` of the sweep's
    estimators. See the module docstring for the rule."""
    cores = max(int(cores), 1)
    if cores == 1:
        return Parallelism("threads", 1, 1, "one core")
    one = _batches(group_sizes, batch_size, 1)
    many = _batches(group_sizes, batch_size, cores)
    if len(many) < 2:
        return Parallelism("threads", 1, cores, f"{sum(group_sizes)} run{'s' * (sum(group_sizes) != 1)}: "
                           "one batch, nothing for a second process")
    if across_min is not None and min(many) < across_min <= min(one):
        return Parallelism("threads", 1, cores, f"{cores} processes would cut the batches to {min(many)} runs, "
                           f"below the {across_min} from which the estimator's kernel across runs is used")
    workers = min(cores, len(many))
    return Parallelism("processes", workers, 1, f"{len(many)} batches of {min(many)}-{max(many)} runs "
                       f"for {workers} of {cores} cores")


@contextlib.contextmanager
def numba_threads(n: int | None) -> Iterator[None]:
    """The compiled kernels of this process on ``n`` threads (at most numba's ``NUMBA_NUM_THREADS``) inside the
    block, as before it afterwards; ``None``: unchanged."""
    _numba = numba_module()
    if n is None or _numba is None:
        yield
        return
    before = _numba.get_num_threads()
    _numba.set_num_threads(max(1, min(int(n), _numba.config.NUMBA_NUM_THREADS)))
    try:
        yield
    finally:
        _numba.set_num_threads(before)
