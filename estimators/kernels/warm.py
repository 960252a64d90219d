"""Compile the built-in estimators' kernels ahead of time into the kernel cache (``vehicle-estimation compile``).

Each estimator is driven for a few steps of a four-wheel run with ``backend="numba"``: the kernels then compile
for exactly the argument types a run passes them (one specialisation per kernel serves every model, sensor,
option and batch size: those are data in the kernels' arrays), and are written to the kernel cache
(:mod:`estimators.kernels.cache`). Run it when building an image, on a fresh cluster node or in CI; every
later process reads the kernels instead of compiling them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from importlib import import_module
from typing import Callable, Sequence

import numpy as np

from ..core.registry import available, get, make

# numba is imported in the function that listens to its compile events (the kernels compile lazily).


__all__ = ["KernelReport", "kernel_table", "warm"]

#: estimator options for the drive: the particle filter resamples at every step (its move kernel compiles too),
#: with few particles
_DRIVE_OPTIONS = {"pf-ukf": {"num_particles": 32, "resample_threshold": 1.0}}
_DRIVE_STEPS = 3


@dataclass(frozen=True)
class KernelReport:
    """One kernel after :func:`warm`: ``how`` is ``"compiled"`` (and written to the cache), ``"cached"`` (read from
    it) or ``"unused"`` (the drive did not call it); the seconds of its compile (wall and CPU, 0 when cached)."""

    kernel: str          #: ``module:function``
    estimators: tuple    #: the estimators that use it
    how: str
    wall_s: float
    cpu_s: float

    @property
    def name(self) -> str:
        return self.kernel.rpartition(":")[2]


def kernel_table(names: Sequence[str] | None = None) -> dict[str, list[str]]:
    """``{kernel: [estimator names]}`` of the estimators ``names`` (default: every registered one), in order of first
    use; estimators without compiled kernels (the numpy-only plugins) are left out."""
    table: dict[str, list[str]] = {}
    for name in (available() if names is None else names):
        for kernel in getattr(get(name), "compiled_kernels", ()):
            table.setdefault(kernel, []).append(name)
    return table


def _dispatcher(kernel: str):
    module, _, attr = kernel.partition(":")
    return getattr(import_module(module), attr)


def _drive(name: str) -> None:
    """A few steps of estimator ``name`` on a four-wheel drive, compiled backend (what a run calls)."""
    est = make(name, model="four-wheel", batch_size=1, backend="numba", **_DRIVE_OPTIONS.get(name, {}))
    est.reset()
    u = np.array([[0.01, 0.01, 0.005, 0.005, 0.02]])
    for t in range(_DRIVE_STEPS):
        est.step(u, np.array([[20.0 + 0.01 * t, 0.05, 0.02]]))


def warm(names: Sequence[str] | None = None, progress: Callable[[KernelReport], None] | None = None
         ) -> list[KernelReport]:
    """Compile (or read from the cache) the kernels of the estimators ``names`` (default: every one with kernels);
    ``progress(report)`` is called once per kernel as soon as it is ready. Returns the reports in order."""
    from numba.core import event

    table = kernel_table(names)
    watched = {kernel: _dispatcher(kernel) for kernel in table}
    by_disp = {id(d): k for k, d in watched.items()}
    done: dict[str, KernelReport] = {}
    stack: list = []

    def report(r: KernelReport) -> None:
        done[r.kernel] = r
        if progress is not None:
            progress(r)

    class _Timer(event.Listener):
        """The outermost compile of each watched kernel (its callees compile inside it)."""

        def on_start(self, ev):
            stack.append((id(ev.data["dispatcher"]), time.perf_counter(), time.process_time()))

        def on_end(self, ev):
            key, t0, c0 = stack.pop()
            kernel = by_disp.get(key)
            if kernel is not None and not any(k in by_disp for k, _, _ in stack) and kernel not in done:
                report(KernelReport(kernel, tuple(table[kernel]), "compiled", time.perf_counter() - t0,
                                    time.process_time() - c0))

    drivers: list[str] = []
    for kernel, users in table.items():
        if users[0] not in drivers:
            drivers.append(users[0])
    with event.install_listener("numba:compile", _Timer()):
        for name in drivers:
            _drive(name)
            for kernel in (k for k, users in table.items() if users[0] == name and k not in done):
                hits = sum(watched[kernel].stats.cache_hits.values())
                report(KernelReport(kernel, tuple(table[kernel]), "cached" if hits else "unused", 0.0, 0.0))
    return [done[k] for k in table]
