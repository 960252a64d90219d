"""Running the tasks: the batch runner, a local process pool and Ray.

:func:`run_task` runs one batch (the same on every executor): it builds each
run's profile, simulates all the batch's distinct data sets in one native vector
env (:func:`estimators.analysis.runs.simulate`, per-run vehicles, seeds and
noise), runs one batched estimator over all its runs
(:func:`~estimators.analysis.runs.estimate`, per-run priors and seeds) and
makes each run's row from :func:`~estimators.analysis.runs.summarize`, the
function behind ``vehicle-estimation run --json``. If the batch raises, each of
its runs is retried alone, so a failing run becomes one row with its ``error``
text and the others are unaffected (a run's result does not depend on its batch).

Executors (:func:`execute`) yield :class:`TaskResult` s as tasks finish:
``"local"`` (``workers`` processes, ``spawn``-started; ``workers=1`` runs in this
process) and ``"ray"`` (Ray tasks, one CPU each, on a local instance started here
or on the cluster at ``ray_address``). Results travel back to the caller, which
writes them: workers need no access to the output directory.

Imported inside functions: Ray (in :func:`_ray`; an optional extra, heavy to import, for ``--executor ray``
alone) and numba (by :mod:`estimators.kernels.runtime`, in the workers' start-up functions; about half a second
and 50 MB that ``import estimators.apps.sweep``, e.g. ``vehicle-estimation report``, does not need). The rest is
imported here: :func:`run_task` needs all of it on its first task.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import re
import signal
import sys
import time
import warnings
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Iterable, Iterator

import numpy as np
import pyarrow as pa

from estimators.analysis import runs as R
from estimators.core.innovations import innovation_fields
from estimators.core.known import format_known
from estimators.kernels.runtime import single_thread
from vehicle_env.errors import VehicleEstimationError
from vehicle_env.models import make_model
from estimators.core.params import SIGNED_STD0
from vehicle_env.params import EXTRA_DEFAULTS, PARAM_NAMES, VehicleParams
from vehicle_env.profiles import HIGHWAY_PREFIX, make_profile

from .parallel import numba_threads
from .plan import Run, Task
from .spec import input_noise_text, option_kwargs
from .store import row_schema, trace_schema, trace_table

__all__ = ["TaskResult", "run_task", "execute", "RayMissing", "EXECUTORS"]

EXECUTORS = ("local", "ray")


@dataclass
class TaskResult:
    task_id: str
    rows: object            #: pyarrow.Table of the batch's rows
    traces: object          #: pyarrow.Table or None
    n_runs: int
    n_failed: int
    wall_time_s: float


class RayMissing(VehicleEstimationError, RuntimeError):
    """``--executor ray`` without Ray installed."""


class WorkerDied(VehicleEstimationError, RuntimeError):
    """A worker process died (killed, out of memory, a crash in native code): the sweep stops; the finished
    batches are saved and ``--resume`` finishes the rest."""


#: thread pools of the numerical libraries: one thread per worker process (the processes are the parallelism,
#: as Ray does for its workers); a value the user set is kept
SINGLE_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


# ------------------------------------------------------------------------------- the batch runner
def _names(model: str, sensor: str, estimate=()):
    """The parameters with ``true_`` columns (the classic layout's and any estimated beyond it: ``mu``, the
    offsets, with an estimator tyre) and the state names."""
    m = make_model(model, sensor=sensor)
    return m.param_names + tuple(n for n in estimate if n not in m.param_names), m.state_names


def _clean(message) -> str:
    """The first line of a warning, without terminal colour codes."""
    return re.sub(r"\x1b\[[0-9;]*m", "", str(message)).strip().splitlines()[0] if str(message).strip() else ""


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _vehicle_params(run: Run):
    return VehicleParams.from_any(dict(run.params))


def _build_profile(task: Task, run: Run):
    """The run's profile, exactly as ``vehicle-estimation run`` builds it; warnings are returned, not shown."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        prof = make_profile(task.profile_path, task.model, params=_vehicle_params(run), duration=task.duration,
                            seed=run.seed)
    notes = [_clean(w.message) for w in caught]
    reason = getattr(prof, "metadata", {}).get("truncated_reason")
    if reason and float(getattr(prof, "duration", math.inf)) < task.duration - 1e-9:
        notes.append(f"profile truncated at {prof.duration:g} s ({reason}); its last input is held")
    return prof, "; ".join(dict.fromkeys(notes))


#: whether a profile kind (path, model, duration) uses the seed, as :func:`_profiles` found it in this process
_SEEDED: dict = {}


def _profiles(task: Task, runs: list[Run]) -> dict:
    """Each distinct profile of the runs, built once: ``{(vehicle, seed or None): (profile, notes)}``.

    A profile depends on the vehicle and, when it uses it, on the seed. highway-env scenarios do (one
    recording per seed); for the others the first vehicle's profile is built with two of the task's seeds
    and compared (once per profile kind in a process: the answer does not depend on the vehicle): identical
    inputs and initial state mean the seed is unused (``sine-steer``; ``multisine`` draws its phases from it)
    and each vehicle is built once. Either way every run gets exactly what
    ``make_profile(..., seed=<its seed>)`` builds. Look a run up with :func:`_profile_key`.
    """
    r0 = runs[0]
    first = _build_profile(task, r0)
    other = next((r for r in runs if r.vehicle == r0.vehicle and r.seed != r0.seed), None)
    kind = (task.profile_path, task.model, task.duration)
    seeded = task.profile_path.startswith(HIGHWAY_PREFIX) or _SEEDED.get(kind, False)
    built = {}
    if other is not None and not seeded and kind not in _SEEDED:    # once per profile kind and worker process
        second = _build_profile(task, other)
        a, b = first[0], second[0]
        seeded = _SEEDED[kind] = not (np.array_equal(np.asarray(a.u), np.asarray(b.u))
                                      and np.array_equal(np.asarray(a.initial_state), np.asarray(b.initial_state)))
        if seeded:
            built[(other.vehicle, other.seed)] = second
    built[(r0.vehicle, r0.seed if seeded else None)] = first
    for r in runs:
        key = (r.vehicle, r.seed if seeded else None)
        if key not in built:
            built[key] = _build_profile(task, r)
    built["seeded"] = seeded
    return built


def _profile_key(built: dict, r: Run) -> tuple:
    return (r.vehicle, r.seed if built["seeded"] else None)


def _true_columns(vehicles: list) -> dict:
    """Per-run true parameters for ``runs.simulate``: ``{name: (B,) array}`` of every parameter; ``J`` only
    when a vehicle gives it (then the others' is their derived inertia), else it stays derived."""
    cols = {n: np.array([getattr(v, n) for v in vehicles], dtype=float) for n in PARAM_NAMES if n != "J"}
    if any(v.J is not None for v in vehicles):
        cols["J"] = np.array([v.inertia for v in vehicles], dtype=float)
    return cols


def plant_kwargs(task: Task, axes: list[dict]) -> dict:
    """The env keywords of the plant settings (``tyre``, ``friction``, ``input_noise``) for runs with ``axes``
    (their axis values): the defaults are left out, a ``friction`` axis gives one friction per run."""
    kw: dict = {}
    if task.tyre != "linear":
        kw["tyre"] = task.tyre
    if "friction" in task.axes:
        kw["friction"] = np.array([a["friction"] for a in axes], dtype=float)
    elif task.friction != 1.0:
        kw["friction"] = float(task.friction)
    if task.input_noise is not None:
        kw["input_noise"] = list(task.input_noise) if isinstance(task.input_noise, tuple) else task.input_noise
    if task.input_delay:
        kw["input_delay"] = float(task.input_delay)
    return kw


def simulate_batch(task: Task, runs: list[Run]):
    """Simulate the distinct data sets of ``runs`` in one vector env; returns ``(sim, notes)`` per run.

    The one function that depends on the environment's per-run API (vehicles, seeds, noise)."""
    keys = list(dict.fromkeys(r.sim_key() for r in runs))
    first = {}
    for r in runs:
        first.setdefault(r.sim_key(), r)
    uniq = [first[k] for k in keys]
    built = _profiles(task, uniq)
    profiles = [built[_profile_key(built, r)][0] for r in uniq]
    ax = [r.axis_values for r in uniq]
    mscale = [a.get("measurement_noise_scale", 1.0) for a in ax]
    pscale = [a.get("process_noise_scale", 1.0) for a in ax]
    true = _true_columns([_vehicle_params(r) for r in uniq])
    true.update({n: float(v) for n, v in task.offsets})          # the sensor offsets: parameters of the plant
    sim = R.simulate(task.model, profiles, true,
                     seeds=[r.seed for r in uniq], sensor=task.sensor, duration=task.duration,
                     measurement_noise_scale=None if all(s == 1.0 for s in mscale) else np.array(mscale),
                     process_noise_scale=None if all(s == 1.0 for s in pscale) else np.array(pscale),
                     **plant_kwargs(task, ax))
    index = {k: i for i, k in enumerate(keys)}
    which = [index[r.sim_key()] for r in runs]
    if which != list(range(len(uniq))):
        sim = R.select_runs(sim, which)
    notes = [built[_profile_key(built, r)][1] for r in runs]
    return sim, notes


def _estimate_batch(task: Task, runs: list[Run], sim):
    B = len(runs)
    names = task.estimate
    axes = [r.axis_values for r in runs]
    init = None
    if "init_scale" in task.axes:
        scale = np.array([a["init_scale"] for a in axes])
        every = {**EXTRA_DEFAULTS, **sim.all_params}
        init = {n: scale * np.broadcast_to(np.asarray(every[n], float), (B,)) for n in names}
    elif task.init:
        init = dict(task.init)
    reset_kwargs = {}
    if "prior_std" in task.axes:
        rel = np.array([a["prior_std"] for a in axes])
        reset_kwargs["theta_std0"] = {n: rel for n in names if n not in SIGNED_STD0}   # offsets: absolute priors
    known = {**R.plant_known(sim), **dict(task.known)} if task.known else None   # None: told the truth
    trace = R.estimate(sim, task.estimator, init=init, estimate_names=names, seed=[r.seed for r in runs],
                       known=known, reset_kwargs=reset_kwargs or None, **option_kwargs(task.options))
    return trace


def _rows(task: Task, runs: list[Run], sim, trace, notes, batch_warnings: str) -> list[dict]:
    """One row per run from :func:`runs.summarize` (the ``run --json`` object) plus the sweep's extras."""
    model_params, state_names = _names(task.model, task.sensor, task.columns_params)
    names = trace.param_names
    final = trace.final
    B = len(runs)
    every = {**EXTRA_DEFAULTS, **sim.all_params}     # a plant without the full layout: offsets 0
    true_all = {n: np.broadcast_to(np.asarray(every[n], float), (B,)) for n in model_params}
    th, cov = final.theta, final.theta_cov
    err = th - np.stack([true_all[n] for n in names], axis=1)
    with np.errstate(all="ignore"):
        try:
            nees = np.einsum("bi,bi->b", err, np.linalg.solve(cov, err[..., None])[..., 0])
        except np.linalg.LinAlgError:
            nees = np.array([_nees_one(err[b], cov[b]) for b in range(B)])
        dof = trace.dof if trace.dof is not None else np.full(trace.nis.shape, sim.z.shape[2])
        used = dof > 0
        dsum = dof.sum(axis=0)
        nis_mean = np.where(dsum > 0, np.where(used, trace.nis, 0.0).sum(axis=0) / np.maximum(dsum, 1), np.nan)
    out = []
    for b, r in enumerate(runs):
        s = R.summarize(sim, trace, run=b)          # its "initial": the prior the estimator used
        row = _base_row(task, r)
        row.update({f"true_{p}": float(true_all[p][b]) for p in model_params})
        for p in names:
            row[f"init_{p}"] = float(s["initial"][p])
            row[f"final_{p}"] = float(s["final"][p])
            row[f"std_{p}"] = float(s["final_std"][p])
            row[f"error_pct_{p}"] = float(s["error_pct"][p])
        conv = s["convergence_time_s"]
        row["convergence_time_s"] = (math.nan if any(conv[p] is None for p in names)
                                     else float(max(conv[p] for p in names)))
        row["nees"] = float(nees[b])
        row["nis_mean"] = float(nis_mean[b])
        row["diverged"] = bool(s["diverged"])
        row["inconsistent"] = bool(final.health.inconsistent[b])
        row.update({k: math.nan if v is None else v for k, v in innovation_fields(final.health, b).items()})
        row["terminated_early"] = bool(s.get("terminated_early", sim.terminated[b]))
        row["termination_reason"] = str(s.get("termination_reason", sim.reason[b] if sim.reason else ""))
        row["steps"] = int(sim.t.shape[0])
        row.update({f"state_rmse_{x}": float(v) for x, v in (s.get("state_rmse") or {}).items()})
        row["warnings"] = "; ".join(n for n in (notes[b], batch_warnings) if n)
        out.append(row)
    return out


def _nees_one(e, P) -> float:
    try:
        return float(e @ np.linalg.solve(P, e))
    except np.linalg.LinAlgError:
        return math.inf


def _base_row(task: Task, r: Run) -> dict:
    row = {"run_id": r.run_id, "sweep": task.sweep, "estimator": r.estimator, "model": task.model,
           "profile": r.profile, "vehicle": r.vehicle, "seed": r.seed}
    row.update(r.axis_values)
    row.update({"sensor": task.sensor, "duration_s": task.duration, "tyre": task.tyre,
                "input_noise": input_noise_text(task.input_noise), "known": format_known(dict(task.known)),
                "batch": task.task_id, "error": "", "warnings": ""})
    if "friction" not in task.axes:
        row["friction"] = float(task.friction)
    return row


def _error_row(task: Task, r: Run, exc: BaseException) -> dict:
    model_params, state_names = _names(task.model, task.sensor, task.columns_params)
    row = _base_row(task, r)
    true = _vehicle_params(r).as_dict()          # J: the inertia in use (derived unless given), as the env's
    row.update({f"true_{p}": float(true[p]) if p in true else math.nan for p in model_params})
    for p in task.columns_params:
        row.update({f"init_{p}": math.nan, f"final_{p}": math.nan, f"std_{p}": math.nan,
                    f"error_pct_{p}": math.nan})
    row.update({"nees": math.nan, "nis_mean": math.nan, "convergence_time_s": math.nan, "diverged": False,
                "inconsistent": False, "terminated_early": False, "termination_reason": "", "steps": 0,
                "log_likelihood": math.nan, "whiteness": math.nan, "whiteness_high": math.nan, "correlated": False})
    row.update({f"state_rmse_{x}": math.nan for x in state_names})
    row["error"] = _one_line(exc)
    return row


def _run(task: Task, runs: list[Run]):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sim, notes = simulate_batch(task, runs)
        trace = _estimate_batch(task, runs, sim)
    batch_warn = "; ".join(dict.fromkeys(f"{w.category.__name__}: {_clean(w.message)}" for w in caught))
    rows = _rows(task, runs, sim, trace, notes, batch_warn)
    traces = trace_table(task, runs, sim, trace, _names(task.model, task.sensor)[1]) if task.traces else None
    return rows, traces


def run_task(task: Task) -> TaskResult:
    """Run one batch; never raises for a run's error (that run's row carries it)."""
    start = time.perf_counter()
    runs = list(task.runs)
    try:
        rows, traces = _run(task, runs)
        trace_parts = [traces]
    except Exception as exc:  # noqa: BLE001 - a run's failure must become its row, whatever it is
        rows, trace_parts = [], []
        if len(runs) == 1:
            rows = [_error_row(task, runs[0], exc)]
        else:   # find the culprit(s): each run alone (its result does not depend on the batch)
            note = f"its batch of {len(runs)} failed ({_one_line(exc)}); the run was redone alone"
            for r in runs:
                try:
                    rr, tt = _run(task, [r])
                    for row in rr:
                        row["warnings"] = "; ".join(w for w in (row["warnings"], note) if w)
                    rows += rr
                    trace_parts.append(tt)
                except Exception as exc1:  # noqa: BLE001
                    rows.append(_error_row(task, r, exc1))
    wall = time.perf_counter() - start
    for row in rows:
        row["wall_time_s"] = wall / len(runs)
    model_params, state_names = _names(task.model, task.sensor, task.columns_params)
    schema = row_schema(model_params, task.columns_params, task.axes, state_names)
    table = pa.Table.from_pylist(rows, schema=schema)
    traces_table = None
    if task.traces:
        parts = [t for t in trace_parts if t is not None]
        traces_table = pa.concat_tables(parts) if parts else trace_schema().empty_table()
        if parts:
            traces_table = traces_table.unify_dictionaries().combine_chunks()
    n_failed = sum(1 for r in rows if r["error"])
    return TaskResult(task.task_id, table, traces_table, len(runs), n_failed, wall)


# ------------------------------------------------------------------------------- executors
def _init_worker() -> None:
    """A local pool worker: Ctrl-C is the parent's, and the compiled kernels run on one thread (the workers
    are the parallelism; a forked worker keeps the parent's numba settings, so the environment is not enough)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    single_thread()


def _mp_context():
    """``fork`` on Linux (a worker starts in milliseconds, with this process's imports and registered
    estimators), ``spawn`` elsewhere. The workers run only this package's code; numpy's OpenBLAS and Arrow
    reinitialise their thread pools after a fork, and the sweep forks before it starts threads of its own."""
    if sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods():
        return mp.get_context("fork")
    return mp.get_context("spawn")


def _local(tasks: list[Task], workers: int, threads: int | None = None) -> Iterator[TaskResult]:
    if workers <= 1 or len(tasks) <= 1:    # in this process, its kernels on ``threads`` threads (None: as set)
        with numba_threads(threads):
            for t in tasks:
                yield run_task(t)
        return
    saved = {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}
    for k in SINGLE_THREAD_ENV:      # inherited by spawned workers (forked ones keep the loaded libraries')
        os.environ.setdefault(k, "1")
    with warnings.catch_warnings():   # Python >= 3.12 warns about fork() in any process with threads (OpenBLAS)
        warnings.filterwarnings("ignore", message=r".*use of fork\(\) may lead to deadlocks",
                                category=DeprecationWarning)
        pool = ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=_mp_context(),
                                   initializer=_init_worker)
        first = pool.submit(run_task, tasks[0])     # with fork, every worker is started here, in this thread
    finished = False
    try:
        try:
            pending = {first} | {pool.submit(run_task, t) for t in tasks[1:]}
        except BrokenProcessPool as exc:    # a worker died while the tasks were being submitted
            raise WorkerDied(f"a worker process died ({exc})") from None
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                try:
                    res = f.result()
                except BrokenProcessPool as exc:
                    raise WorkerDied(f"a worker process died ({exc})") from None
                yield res
        finished = True
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        if finished:
            pool.shutdown(wait=True)
        else:   # interrupted (Ctrl-C, an error, the caller stopped): stop the workers now
            procs = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                if p.is_alive():
                    p.terminate()
            for p in procs:
                p.join(timeout=5)


def _run_task_one_thread(task: Task) -> TaskResult:
    """A Ray task (``num_cpus=1``): the compiled kernels on one thread, as in the local pool's workers."""
    single_thread()
    return run_task(task)


def _ray(tasks: list[Task], workers: int | None, address: str | None, quiet: bool) -> Iterator[TaskResult]:
    try:
        import ray
    except ImportError:
        raise RayMissing('--executor ray needs Ray: pip install "vehicle-estimation[ray]" '
                         '(from a checkout: pip install ".[ray]")') from None
    started = False
    pending: list = []
    if not ray.is_initialized():
        kw = dict(include_dashboard=False, log_to_driver=not quiet, logging_level="ERROR")
        if address is None:
            kw["num_cpus"] = workers or os.cpu_count() or 1
        ray.init(address=address, **kw)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=1)(_run_task_one_thread)
        pending = [remote.remote(t) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    res = ray.get(ref)
                except ray.exceptions.RayError as exc:   # a worker died (Python errors are rows already)
                    raise WorkerDied(f"a Ray task failed: {_one_line(exc)}") from None
                yield res
    finally:
        if pending:
            for ref in pending:
                ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def execute(tasks: Iterable[Task], executor: str = "local", workers: int | None = None,
            ray_address: str | None = None, quiet: bool = False, threads: int | None = None) -> Iterator[TaskResult]:
    """Run ``tasks``; yields each :class:`TaskResult` as its task finishes (in completion order). ``threads``: the
    compiled kernels' threads when the local executor runs the tasks in this process (``workers`` 1)."""
    tasks = list(tasks)
    if executor == "local":
        yield from _local(tasks, workers or os.cpu_count() or 1, threads)
    elif executor == "ray":
        yield from _ray(tasks, workers, ray_address, quiet)
    else:
        raise ValueError(f"unknown executor {executor!r}; valid executors are {', '.join(EXECUTORS)}")
