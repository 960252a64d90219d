"""Part (e) of ``vehicle-estimation bench``: sweeps batched, on 1 and N = cores workers and on Ray, against their runs
one at a time through the single-run path (``vehicle-estimation run --json``), and what a large sweep costs the driver.

``sweep_batching_speedup`` -- the same 256 runs one at a time through the single-run path (the command line's
``run``, handed in as ``run_cli``, in this process) against the sweep with 1 worker; ``sweep_parallel_efficiency``
-- throughput (runs/s) of N workers over N times that of 1, every worker on one compiled-kernel thread
(:func:`_scaling`); ``sweep_ray_overhead`` -- Ray (N CPUs, instance already running, as on a cluster) against
the local pool of N workers, ``t_ray / t_local - 1``; ``sweep_ray_overhead_with_startup`` includes starting the
local Ray instance.
"""

from __future__ import annotations

import contextlib
import gc
import io
import multiprocessing as mp
import os
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Callable

from vehicle_env.params import VehicleParams

from ..sweep import parse_spec, run_sweep
from ..sweep.plan import expand, plan_tasks
from .worker import proc_status_mb, task_memory

__all__ = ["BENCH_SWEEP", "bench_sweep", "bench_sweep_scale"]


#: the benchmark sweep: 16 drawn vehicles x 8 seeds x 2 prior offsets = 256 four-wheel runs of dukf
BENCH_SWEEP = {
    "name": "bench", "model": "four-wheel", "estimators": ["dukf"], "profiles": ["sine-steer"], "duration": 20.0,
    "seeds": 8, "vehicle_ranges": {"count": 16, "m": [1200.0, 2200.0], "Cx": [1.0e5, 2.0e5],
                                   "Cy": [3.0e4, 8.0e4]},
    "vary": {"init_scale": [0.8, 1.2]},
}


def _single_run_argv(spec, run) -> list[str]:
    """``vehicle-estimation run --json`` arguments of one sweep run (same settings and seed)."""
    true = dict(run.params)
    vp = VehicleParams.from_any(true)
    scale = run.axis_values.get("init_scale", 1.0)
    init = ",".join(f"{n}={scale * getattr(vp, n)!r}" for n in spec.estimate)
    return ["run", "--json", "--model", spec.model, "--estimator", run.estimator, "--profile", run.profile,
            "--true", ",".join(f"{n}={v!r}" for n, v in true.items()), "--init", init,
            "--duration", repr(spec.duration), "--seed", str(run.seed), "--sensor", spec.sensor]


def bench_sweep_scale(n_runs: int = 10**6, progress=print) -> dict:
    """What a sweep of ``n_runs`` costs the driver (planning time and memory) and what traces cost on disk.

    Planning: 1000 drawn vehicles x (``n_runs`` / 4000) seeds x 2 x 2 axis values, one estimator and profile,
    in batches of 256; memory is the growth of this process's RSS (the plan is kept alive until measured).
    Traces: 8 four-wheel runs of 20 s with ``traces = true`` (0.1 s samples), Parquet bytes per run.
    """
    seeds = max(1, n_runs // 4000)
    spec = parse_spec({"model": "four-wheel", "estimators": ["dukf"], "profiles": ["sine-steer"], "duration": 30.0,
                       "seeds": seeds, "vehicle_ranges": {"count": 1000, "m": [1000.0, 2200.0]},
                       "vary": {"init_scale": [0.8, 1.2], "measurement_noise_scale": [1.0, 3.0]}})
    progress(f"  (e) planning a sweep of {spec.run_count} runs")
    gc.collect()
    rss0 = proc_status_mb("VmRSS")
    t0 = time.perf_counter()
    tasks = plan_tasks(spec, workers=100)
    plan_s = time.perf_counter() - t0
    plan_mb = proc_status_mb("VmRSS") - rss0
    out = {"sweep_plan_runs": spec.run_count, "sweep_plan_tasks": len(tasks), "sweep_plan_s": plan_s,
           "sweep_plan_mb": plan_mb}
    del tasks
    data = dict(BENCH_SWEEP, traces=True, seeds=1, vary={})
    data["vehicle_ranges"] = dict(BENCH_SWEEP["vehicle_ranges"], count=8)
    tspec = parse_spec(data)
    progress(f"  (e) traces of {tspec.run_count} runs of {tspec.duration:g} s (trace_dt {tspec.trace_dt:g} s)")
    with tempfile.TemporaryDirectory() as tmp:
        run_sweep(tspec, tmp, workers=1, quiet=True)
        size = sum(f.stat().st_size for f in (Path(tmp) / "traces").glob("*.parquet"))
    out["sweep_trace_bytes_per_run"] = size / tspec.run_count
    out["sweep_trace_samples_per_run"] = int(round(tspec.duration / tspec.trace_dt))
    return out


def _median(values) -> float:
    return float(statistics.median(values))


def _scaling(timed, n: int, repeats: int, cores: int) -> dict:
    """The sweep's scaling: 1 worker and ``N = cores`` worker processes, each on one compiled-kernel thread (and, for
    comparison, this process with its kernels on ``N`` threads), ``repeats`` times interleaved. Throughput is runs
    per second; ``sweep_parallel_efficiency`` = throughput(N) / (N throughput(1)), the median of the repeats' (each
    repeat's pair measured back to back), with its range; ``sweep_parallel_efficiency_cpu`` the same from CPU time
    (``cpu(1) / cpu(N)``: the work the N workers add, which other jobs on the machine do not change)."""
    N = max(cores, 2)
    one, many, thr = [], [], []
    for i in range(repeats):
        one.append(timed(f"1 worker, 1 thread, repeat {i + 1}", workers=1, threads=1))
        many.append(timed(f"{N} workers, repeat {i + 1}", workers=N))
        thr.append(timed(f"1 process, {N} threads, repeat {i + 1}", workers=1, threads=N))
    eff = [a[0] / (N * b[0]) for a, b in zip(one, many)]
    eff_cpu = [a[1] / b[1] for a, b in zip(one, many)]
    w1, wn, wt = (_median(w for w, _ in x) for x in (one, many, thr))
    return {"sweep_scaling_workers": N, "sweep_repeats": repeats,
            "sweep_1_worker_s": w1, "sweep_1_worker_cpu_s": _median(c for _, c in one),
            "sweep_n_workers_s": wn, "sweep_n_workers_cpu_s": _median(c for _, c in many), "sweep_threads_s": wt,
            "sweep_throughput_1_runs_s": n / w1, "sweep_throughput_n_runs_s": n / wn,
            "sweep_parallel_efficiency": _median(eff), "sweep_parallel_efficiency_min": min(eff),
            "sweep_parallel_efficiency_max": max(eff), "sweep_parallel_efficiency_cpu": _median(eff_cpu),
            "sweep_workers_speedup": w1 / wn, "sweep_threads_speedup": w1 / wt,
            "sweep_scaling_walls_s": {"1_worker": [w for w, _ in one], "n_workers": [w for w, _ in many],
                                      "threads": [w for w, _ in thr]}}


def bench_sweep(run_cli: Callable[[list], int], quick: bool = False, ray: bool = True, singles: int | None = None,
                repeats: int = 3, progress=print) -> dict:
    """(e): the sweep :data:`BENCH_SWEEP` batched (1 and 2 workers, Ray) against its runs one at a time.

    ``run_cli``: the command line's ``main`` (argv -> exit status), whose ``run --json`` is the single-run path
    (handed in by the command: the benchmark sits below the command line). The single-run path is timed on ``singles`` of the 256 runs (every ``256 / singles``-th, default 32;
    each run's cost does not depend on the others) and scaled to all of them. The scaling sweeps are timed
    ``repeats`` times, interleaved, and their medians kept (:func:`_scaling`); Ray's the fastest (its cold start once).
    """
    data = dict(BENCH_SWEEP)
    if quick:
        data["duration"] = 5.0
    spec = parse_spec(data)
    all_runs = [r for g in expand(spec).values() for r in g]
    n = len(all_runs)
    k = singles or (8 if quick else 32)
    out: dict = {"sweep_runs": n, "sweep_duration_s": spec.duration}
    with tempfile.TemporaryDirectory() as tmp:
        def timed(label, **kw):
            """Wall and CPU seconds (this process and its reaped children: the pool's workers) of one sweep."""
            import pandas as pd     # heavy: only here

            progress(f"  (e) sweep of {n} runs ({spec.duration:g} s four-wheel dukf): {label}")
            c0, t0 = os.times(), time.perf_counter()
            res = run_sweep(spec, f"{tmp}/{label.replace(' ', '_').replace(',', '')}", quiet=True, **kw)
            wall, c1 = time.perf_counter() - t0, os.times()
            cpu = (c1.user - c0.user) + (c1.system - c0.system) + (c1.children_user - c0.children_user) \
                + (c1.children_system - c0.children_system)
            if res.failed:
                raise RuntimeError(f"benchmark sweep {label}: {res.failed} runs failed")
            if pd.read_parquet(res.out / "runs", columns=["warnings"])["warnings"].str.contains("redone alone").any():
                raise RuntimeError(f"benchmark sweep {label}: batches failed and were redone run by run")
            return wall, cpu

        out.update(_scaling(timed, n, repeats, os.cpu_count() or 1))
        if ray:
            try:
                import ray as ray_mod
            except ImportError:
                ray_mod = None
                progress("  (e) Ray is not installed: no sweep_ray_overhead")
            if ray_mod is not None:
                cpus = out["sweep_scaling_workers"]
                out["sweep_ray_cold_s"] = timed("ray starting its instance", executor="ray", workers=cpus)[0]
                ray_mod.init(num_cpus=cpus, include_dashboard=False, logging_level="ERROR")
                try:
                    out["sweep_ray_s"] = min(timed(f"ray instance running, repeat {i + 1}", executor="ray",
                                                   workers=cpus)[0] for i in range(repeats))
                finally:
                    ray_mod.shutdown()
                out["sweep_ray_overhead"] = out["sweep_ray_s"] / out["sweep_n_workers_s"] - 1.0
                out["sweep_ray_overhead_with_startup"] = out["sweep_ray_cold_s"] / out["sweep_n_workers_s"] - 1.0
        files = list((Path(tmp) / "1_worker_1_thread_repeat_1" / "runs").glob("*.parquet"))
        out["sweep_bytes_per_row"] = sum(f.stat().st_size for f in files) / n
        out["sweep_batch_files_1_worker"] = len(files)
    task = plan_tasks(spec, batch_size=n, workers=1)[0]
    progress(f"  (e) memory of one task of {task.size} runs in a fresh worker process")
    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
        base, peak = pool.submit(task_memory, task).result()
    out.update(sweep_worker_base_rss_mb=base, sweep_task_peak_rss_mb=peak, sweep_task_runs=task.size)
    out.update(bench_sweep_scale(progress=progress))
    picks = all_runs[:: max(1, n // k)][:k]
    progress(f"  (e) the single-run path (vehicle-estimation run --json): {len(picks)} of the {n} runs")
    t0 = time.perf_counter()
    for r in picks:
        with contextlib.redirect_stdout(io.StringIO()):
            if run_cli(_single_run_argv(spec, r)) != 0:
                raise RuntimeError(f"benchmark single run {r.run_id} failed")
    per_run = (time.perf_counter() - t0) / len(picks)
    out.update(sweep_single_run_s=per_run, sweep_single_runs_timed=len(picks),
               sweep_singles_total_s=per_run * n,
               sweep_batching_speedup=per_run * n / out["sweep_1_worker_s"])
    return out
