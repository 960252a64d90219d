"""Expanding a sweep spec into runs, and grouping the runs into batches (the tasks).

A *run* is one (profile, estimator, vehicle, seed, axis values) point of the
full-factorial grid; it becomes one row of the results. Runs that share the
model, profile, duration, sensor, plant (tyre, input noise) and estimator settings
(``known`` included) form a *group*: every run of a sweep shares all but the profile
and the estimator. A group
is cut into *batches* of at most ``batch_size`` runs, and each batch is one task:
one native vector env and one batched estimator run all its runs together, each
with its own vehicle, seed, prior and noise. Results do not depend on the cut
(each run has its own random streams), so batch sizes and worker counts are free.

Within a group the runs are ordered vehicle, seed, then the axes that change the
simulated data (:data:`~estimators.apps.sweep.spec.SIM_AXES`), then the axes that change
only the estimation, so that runs sharing the same simulated data are neighbours
(a batch simulates each distinct data set once).
"""

from __future__ import annotations

import gc
import hashlib
import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

from .spec import SIM_AXES, SweepSpec, considered

__all__ = ["Run", "Task", "expand", "plan_tasks", "run_id"]


class Run(NamedTuple):
    """One point of the grid (one result row). A NamedTuple: a sweep holds up to millions of them."""

    run_id: str
    estimator: str
    profile: str          #: as written in the spec
    vehicle: str          #: vehicle name
    params: tuple         #: the vehicle's explicit parameters ((name, value), ...)
    seed: int
    axes: tuple           #: ((axis, value), ...) in the spec's vary order

    @property
    def axis_values(self) -> dict:
        return dict(self.axes)

    def sim_key(self) -> tuple:
        """Runs with the same key share their simulated data."""
        return (self.profile, self.vehicle, self.seed) + tuple(v for a, v in self.axes if a in SIM_AXES)


@dataclass(frozen=True)
class Task:
    """A batch of runs of one group, with everything a worker needs (plain, picklable data)."""

    task_id: str
    sweep: str
    model: str
    profile: str          #: the name in the spec
    profile_path: str     #: what make_profile gets
    duration: float
    sensor: str
    estimator: str
    estimate: tuple
    init: tuple           #: ((name, value), ...) fixed prior mean, or ()
    options: tuple        #: the estimator's options ((key, value), ...)
    axes: tuple           #: axis names of the sweep (the columns), in order
    traces: bool
    trace_dt: float
    runs: tuple           #: Run, ...
    tyre: str = "linear"  #: the plant's tyres
    friction: float = 1.0  #: the plant's friction (unless "friction" is an axis: per run)
    input_noise: object = None   #: the plant's input noise std: None, a float or a tuple (one per channel)
    known: tuple = ()     #: what the estimators are told: ((name, value or (mean, std)), ...)
    input_delay: float = 0.0   #: the plant's input delay (s)
    offsets: tuple = ()   #: the plant's sensor offsets ((name, value), ...)

    @property
    def size(self) -> int:
        return len(self.runs)

    @property
    def considered(self) -> tuple:
        """Known parameters with an uncertainty: estimated with that prior (their columns follow ``estimate``)."""
        return considered(self.known)

    @property
    def columns_params(self) -> tuple:
        """The parameters with estimate columns (``final_<p>``, ...): the estimator's ``param_names``."""
        return tuple(self.estimate) + self.considered


def _fmt(v: float) -> str:
    return repr(float(v))


def run_id(estimator: str, profile: str, vehicle: str, seed: int, axes: Sequence) -> str:
    """The stable, readable id of a run: ``estimator|profile|vehicle|seed=s|axis=value|...``."""
    return "|".join([estimator, profile, vehicle, f"seed={int(seed)}"] + [f"{a}={_fmt(v)}" for a, v in axes])


def _axis_grid(vary: tuple) -> list[tuple]:
    combos: list[tuple] = [()]
    for axis, values in vary:
        combos = [c + ((axis, v),) for c in combos for v in values]
    return combos


def expand(spec: SweepSpec) -> dict[tuple, list[Run]]:
    """All runs of the spec by group ``(profile, estimator)``, each group in its canonical order."""
    sim_axes = tuple((a, v) for a, v in spec.vary if a in SIM_AXES)
    est_axes = tuple((a, v) for a, v in spec.vary if a not in SIM_AXES)
    order = [a for a, _ in spec.vary]
    combos = []        # (axes in the spec's order, the run_id suffix), estimation axes innermost
    for sa in _axis_grid(sim_axes):
        for ea in _axis_grid(est_axes):
            d = dict(sa + ea)
            axes = tuple((a, d[a]) for a in order)
            combos.append((axes, "".join(f"|{a}={_fmt(v)}" for a, v in axes)))
    groups: dict[tuple, list[Run]] = {}
    gc_was_on = gc.isenabled()
    gc.disable()            # millions of small tuples, no cycles: the cyclic collector would only slow this down
    try:
        for profile in spec.profiles:
            for est in spec.estimators:
                runs = []
                for veh in spec.vehicles:
                    for seed in spec.seeds:
                        prefix = f"{est}|{profile}|{veh.name}|seed={int(seed)}"
                        runs.extend(Run(prefix + suffix, est, profile, veh.name, veh.params, int(seed), axes)
                                    for axes, suffix in combos)
                groups[(profile, est)] = runs
    finally:
        if gc_was_on:
            gc.enable()
    return groups


def _cut(runs: list, pieces: int) -> list[list]:
    """``runs`` cut into ``pieces`` contiguous, nearly equal batches."""
    n = len(runs)
    bounds = [round(i * n / pieces) for i in range(pieces + 1)]
    return [runs[a:b] for a, b in zip(bounds, bounds[1:]) if b > a]


def task_id(runs: Sequence[Run]) -> str:
    """A batch's id: a hash of its run ids (the same batch always gets the same file name)."""
    h = hashlib.sha1("\n".join(r.run_id for r in runs).encode()).hexdigest()
    return h[:16]


def plan_tasks(spec: SweepSpec, skip: set | frozenset = frozenset(), batch_size: int | None = None,
               workers: int = 1) -> list[Task]:
    """The tasks that run every run not in ``skip`` (run ids), in groups of at most ``batch_size``.

    A group of ``n`` runs is cut into ``max(ceil(n / batch_size), ceil(workers * n / N))`` batches (``N``: all
    runs to do), so that a small sweep still gives every worker a batch. The biggest batches come first.
    """
    bs = int(spec.batch_size if batch_size is None else batch_size)
    if bs < 1:
        raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")
    groups = {k: [r for r in runs if r.run_id not in skip] for k, runs in expand(spec).items()}
    total = sum(len(r) for r in groups.values())
    paths = dict(zip(spec.profiles, spec.profile_paths))
    tasks = []
    for (profile, est), runs in groups.items():
        if not runs:
            continue
        pieces = max(math.ceil(len(runs) / bs), math.ceil(max(int(workers), 1) * len(runs) / total))
        for batch in _cut(runs, min(pieces, len(runs))):
            tasks.append(Task(task_id(batch), spec.name, spec.model, profile, paths[profile], spec.duration,
                              spec.sensor, est, spec.estimate, spec.init,
                              dict(spec.estimator_options).get(est, ()), spec.axes, spec.traces, spec.trace_dt,
                              tuple(batch), tyre=spec.tyre, friction=spec.friction, input_noise=spec.input_noise,
                              known=spec.known, input_delay=spec.input_delay, offsets=spec.offsets))
    tasks.sort(key=lambda t: -t.size)
    return tasks
