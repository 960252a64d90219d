"""One sweep from spec to Parquet dataset: plan, execute, store, with progress and resume."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from importlib.metadata import version
from pathlib import Path

from estimators.core.limits import (MAX_RUN_STEPS_PER_S, OutputError, RequestTooLarge, batch_bytes, check,
                                    check_output_dir, particles_of, steps_of)
from estimators.kernels.runtime import num_threads
import vehicle_env
from vehicle_env.errors import VehicleEstimationError
from vehicle_env.models import make_model

from .execute import EXECUTORS, execute
from .parallel import Parallelism, across_runs_min_batch, choose
from .plan import expand, plan_tasks
from .spec import SweepSpec
from .store import SWEEP_JSON, Store, StoreError, read_column

# ray (optional extra) and tqdm are imported in the functions that use them: ray only with --executor ray,
# tqdm only when progress is shown.


__all__ = ["run_sweep", "SweepOutcome", "SweepError", "package_version"]


class SweepError(VehicleEstimationError):
    """A sweep that cannot start (existing output, a spec that differs on --resume, bad options)."""


@dataclass(frozen=True)
class SweepOutcome:
    out: Path
    total: int          #: rows of the whole sweep
    skipped: int        #: rows already written (``resume``)
    ran: int            #: rows run now
    failed: int         #: rows with an error, over the whole dataset
    wall_time_s: float
    tasks: int


def package_version() -> str:
    try:
        return version("vehicle-estimation")
    except Exception:  # noqa: BLE001 - not installed as a distribution (a bare checkout)

        return vehicle_env.__version__


def _normalised(d) -> dict:
    return json.loads(json.dumps(d))


def _first_difference(a: dict, b: dict) -> str:
    for k in list(a) + [k for k in b if k not in a]:
        if a.get(k) != b.get(k):
            return k
    return "?"


def run_sweep(spec: SweepSpec, out, *, workers: int | None = None, executor: str = "local",
              ray_address: str | None = None, resume: bool = False, quiet: bool = False,
              batch_size: int | None = None, stream=None, threads: int | None = None) -> SweepOutcome:
    """Run every run of ``spec`` not yet in ``out`` and write the dataset (see :mod:`estimators.apps.sweep.store`).

    ``workers``: ``None`` chooses processes or threads (:func:`~estimators.apps.sweep.parallel.choose`), ``1`` runs
    in this process (its compiled kernels on ``threads`` threads; ``None``: as numba is set), more are worker
    processes with one thread each. The choice is printed in one line and kept in ``sweep.json``.

    Raises :class:`SweepError` before anything is written when ``out`` already holds a sweep and ``resume``
    is false, or holds a different sweep. ``KeyboardInterrupt`` leaves the finished batches in place.
    """
    from tqdm import tqdm

    if executor not in EXECUTORS:
        raise SweepError(f"--executor: unknown executor {executor!r}; valid executors are {', '.join(EXECUTORS)}")
    if workers is not None and (isinstance(workers, bool) or int(workers) != workers or workers < 1):
        raise SweepError(f"--workers must be a positive integer, got {workers!r}")
    if batch_size is not None and (isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1):
        raise SweepError(f"--batch-size must be a positive integer, got {batch_size!r}")
    if ray_address is not None and executor != "ray":
        raise SweepError("--ray-address is only used with --executor ray")
    if executor == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise SweepError('--executor ray needs Ray: pip install "vehicle-estimation[ray]" '
                             '(from a checkout: pip install ".[ray]")') from None

    try:
        check_output_dir(out, "--out")
    except OutputError as exc:
        raise SweepError(str(exc)) from None
    store = Store(out)
    spec_dict = _normalised(spec.to_dict())
    try:
        meta = store.read_meta()
    except StoreError as exc:
        raise SweepError(f"--out: {exc}; not a sweep this command wrote (choose another directory)") from None
    if store.exists() and not resume:
        raise SweepError(f"--out {str(out)!r} already holds a sweep; pass --resume to finish it, "
                         "or choose another directory")
    if resume and meta is not None and _normalised(meta.get("spec")) != spec_dict:
        key = _first_difference(spec_dict, _normalised(meta.get("spec") or {}))
        raise SweepError(f"--resume: the spec differs from the one in {str(Path(out) / SWEEP_JSON)!r} "
                         f"(key {key!r}); resume with the same spec, or use another --out")
    if resume and meta is None and store.batch_files():
        raise SweepError(f"--resume: {str(out)!r} has batch files but no {SWEEP_JSON}; not a sweep directory")
    try:
        done = store.done_run_ids() if resume else set()
    except StoreError as exc:
        raise SweepError(f"--resume: {exc}; move it away, or use another --out") from None
    total = spec.run_count
    par = _parallelism(spec, workers, executor, batch_size, threads)
    workers = par.workers
    _check_batches(spec, workers, executor, ray_address, batch_size)
    if not quiet:     # before the planning, which takes a while for millions of runs

        work = total * spec.steps
        print(f"sweep {spec.name}: {total:,} runs of {spec.steps:,} steps ({work:.3g} run-steps, at least "
              f"{work / MAX_RUN_STEPS_PER_S:.3g} CPU s); {par.line()}; planning the batches",
              file=stream or sys.stderr, flush=True)
    all_ids = {r.run_id for runs in expand(spec).values() for r in runs}
    done &= all_ids
    tasks = plan_tasks(spec, skip=done, batch_size=batch_size, workers=workers)
    if resume:
        store.prepare_resume()
    else:
        store.prepare()
    meta = {"name": spec.name, "spec": spec_dict, "version": package_version(), "run_count": total,
            "created": (meta or {}).get("created") or datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "status": "running", "executor": executor, "workers": workers, "parallelism": par.as_dict()}
    store.write_meta(meta)
    start = time.perf_counter()
    ran = 0
    failed = count_failed(store) if done else 0
    monitor, tqdm.monitor_interval = tqdm.monitor_interval, 0   # no monitor thread: the pool may fork
    try:
        bar = tqdm(total=total, initial=len(done), unit="run", desc=spec.name, file=stream or sys.stderr,
                   disable=quiet, dynamic_ncols=True, smoothing=0.1)
    finally:
        tqdm.monitor_interval = monitor
    status = "interrupted"
    try:
        in_process = par.mode == "threads" and (par.chosen or threads is not None)
        for res in execute(tasks, executor=executor, workers=workers, ray_address=ray_address, quiet=quiet,
                           threads=par.threads if in_process else None):
            store.write_batch(res.task_id, res.rows, res.traces)
            ran += res.n_runs
            bar.update(res.n_runs)
            if res.n_failed:
                failed += res.n_failed
                bar.set_postfix(failed=failed, refresh=False)
        status = "complete"
    finally:
        bar.close()
        meta.update(status=status, failed=failed, finished=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                    completed=len(store.done_run_ids()))
        store.write_meta(meta)
        if status == "complete":
            store.cleanup()
    return SweepOutcome(Path(out), total, len(done), ran, failed, time.perf_counter() - start, len(tasks))


def _parallelism(spec: SweepSpec, workers, executor: str, batch_size, threads) -> Parallelism:
    """What runs where: :func:`~estimators.apps.sweep.parallel.choose` for ``workers=None`` on the local executor
    (from the spec's group sizes, as :func:`_check_batches` sees them), else what was asked."""
    cores = os.cpu_count() or 1
    if executor == "ray":
        n = workers or cores
        return Parallelism("processes", n, 1, f"Ray tasks, one CPU each{'' if workers else f', {n} CPUs'}",
                           chosen=False)
    if workers is None:
        groups = len(spec.profiles) * len(spec.estimators)
        bs = int(spec.batch_size if batch_size is None else batch_size)
        return choose([spec.run_count // groups] * groups, cores, bs, across_runs_min_batch(spec.estimators))
    if workers == 1:
        return Parallelism("threads", 1, int(threads or num_threads()), "--workers 1", chosen=False)
    return Parallelism("processes", int(workers), 1, f"--workers {workers}", chosen=False)


def _check_batches(spec: SweepSpec, workers: int, executor: str, ray_address, batch_size) -> None:
    """The batches running at the same time on this machine (``workers`` of the biggest; one on this process
    with ``--workers 1``; none with a Ray cluster's ``--ray-address``) must fit in its memory. Checked from the
    spec before the planning: every group has ``run_count / (profiles x estimators)`` runs, cut as
    :func:`~estimators.apps.sweep.plan.plan_tasks` cuts them (a resumed sweep's batches are no bigger)."""
    if executor == "ray" and ray_address is not None:
        return
    groups = len(spec.profiles) * len(spec.estimators)
    n = spec.run_count // groups
    bs = int(spec.batch_size if batch_size is None else batch_size)
    pieces = min(n, max(math.ceil(n / bs), math.ceil(max(int(workers), 1) / groups)))
    biggest = math.ceil(n / pieces)
    steps = steps_of(spec.duration, spec.dt)
    k = len(spec.estimate) + len(spec.considered)
    per_batch = max(batch_bytes(spec.model, steps, biggest, k, particles_of(e, spec.options(e)))
                    for e in spec.estimators)
    if spec.traces:     # long-format rows (run, time, variable, value) of every sample of every run

        nx = make_model(spec.model).nx
        samples = min(steps, spec.duration / spec.trace_dt) + 1
        per_batch += biggest * samples * 2 * (k + nx) * 64
    parallel = min(int(workers), groups * pieces)
    opt = "--batch-size" if batch_size is not None else "batch_size (or --batch-size)"
    try:
        check(per_batch, f"{opt} {bs}: a batch of {biggest} runs of {steps:.3g} steps",
              "choose a smaller batch size")
        check(parallel * per_batch, f"--workers {parallel}: {parallel} batches of {biggest} runs at a time",
              "choose fewer workers or a smaller batch size")
    except RequestTooLarge as exc:
        raise SweepError(str(exc)) from None


def count_failed(store: Store) -> int:
    n = 0
    for p in store.batch_files():
        col = read_column(p, "error")
        n += sum(1 for e in col if e)
    return n
