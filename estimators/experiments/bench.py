"""``vehicle-estimation bench``: our batched filters and vector env against the filterpy / Gymnasium baselines.

Everything is measured in the same process on the current machine, and reported
as ratios:

(a) ``dukf_step_speedup``: time of one Dual UKF step on the four-wheel model
    (B = 1) of :class:`~estimators.experiments.baseline.FilterpyDualUKF` (two
    interlinked filterpy UKFs) divided by ours, ours configured to compute exactly
    the same numbers (:data:`BASELINE_EQUIVALENT`, checked in ``tests/test_baseline.py``);
(b) ``<name>_batch_speedup``: estimator-steps per second at B = 1024 for each
    estimator, divided by the baseline's steps per second (``dukf_batch_speedup``
    for the Dual UKF);
(c) ``vector_env_speedup``: environment steps per second of the native vector env
    against ``gymnasium.vector.SyncVectorEnv`` over the same number of single envs;
(d) ``dynamax_step_ratio``, ``dynamax_batch_ratio``, ``dynamax_sequence_ratio``: the joint UKF against
    dynamax (JAX) in three modes (:mod:`estimators.experiments.peers`), when the ``peers`` extra is installed;
(e) sweeps (:func:`bench_sweep`, the sweep :data:`BENCH_SWEEP` of 256 runs):
    ``sweep_batching_speedup`` -- the same 256 runs one at a time through the single-run path
    (``vehicle-estimation run --json``, in this process) against the sweep with 1 worker;
    ``sweep_workers_speedup`` -- 1 worker against 2 workers;
    ``sweep_ray_overhead`` -- Ray (2 CPUs, instance already running, as on a cluster) against the local
    pool of 2 workers, ``t_ray / t_local - 1``; ``sweep_ray_overhead_with_startup`` includes starting the
    local Ray instance.
(f) ``excitation_vector_speedup``: the same for the RL task ``VehicleExcitation-v0`` (256 envs; the
    native task runs one batched estimator, the baseline one estimator per env).

Also reported (:func:`start_times`): ``cold_start_s`` and ``warm_start_s``, the default ``vehicle-estimation run``
(four-wheel, dukf, 60 s drive) in a fresh process with an empty kernel cache (the first estimate after an
install: the kernels compile) and with the cache warm, the same for each built-in estimator with kernels; with
the ``peers`` extra ``dynamax_cold_start_s`` (a fresh process to the same joint UKF's first jitted filter over a
6000-step sequence, :func:`estimators.experiments.peers.dynamax_cold_start`) and ``cold_start_ratio`` =
dynamax's / ours.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

import estimators
from vehicle_env.defaults import INITIAL_STATE, measurement_noise, process_noise
from vehicle_env.models import make_model
from vehicle_env.models.tyre import slips_for_acceleration
from vehicle_env.params import DEFAULT_PARAMS

from .baseline import FilterpyDualUKF
from .paper import PAPER_GUESS



def synthetic_four_wheel_data(steps: int, batch: int, seed: int = 0):
    """A speed-varying, steering four-wheel trajectory: ``u (T, B, 5)``, ``z (T, B, 3)``."""
    model = make_model("four-wheel")
    rng = np.random.default_rng(seed)
    p = DEFAULT_PARAMS
    theta = np.broadcast_to(p.theta(model.param_names), (batch, model.ntheta))
    x = np.broadcast_to(np.array(INITIAL_STATE["four-wheel"]), (batch, 3)).copy()
    t = np.arange(steps) * model.dt
    accel = 1.5 * np.sin(2 * np.pi * t / 20.0)
    delta = 0.03 * np.sin(2 * np.pi * 0.3 * t) + 0.02 * np.sin(2 * np.pi * 0.11 * t)
    qn, rn = process_noise("four-wheel"), measurement_noise("four-wheel", "full-state")
    us, zs = np.empty((steps, batch, 5)), np.empty((steps, batch, 3))
    for i in range(steps):
        u = np.concatenate([slips_for_acceleration(accel[i], x[:, 0], p.m, p.Cx, p.CA),
                            np.full((batch, 1), delta[i])], axis=1)
        x = model.step(x, u, theta) + qn * rng.standard_normal((batch, 3))
        us[i], zs[i] = u, model.measure(x, u, theta) + rn * rng.standard_normal((batch, 3))
    return model, us, zs


def _time_per_call(fn: Callable[[int], None], n: int, repeats: int = 3) -> float:
    """Best-of-``repeats`` seconds per call of ``fn(i)`` over ``n`` calls."""
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(n):
            fn(i)
        best = min(best, (time.perf_counter() - start) / n)
    return best


#: options under which our dukf computes exactly what FilterpyDualUKF computes (tests/test_baseline.py)
BASELINE_EQUIVALENT = {"recurrent": False, "param_innovation": "measurement", "param_noise_decay": 1.0}


def _make_ours(name: str, batch: int, **kwargs):
    est = estimators.make(name, model="four-wheel", batch_size=batch, **kwargs)
    est.reset(theta0=PAPER_GUESS)
    return est


def bench_dual_step(steps: int = 300, progress=print) -> dict:
    """(a): one dual UKF step (B = 1), ours vs two interlinked filterpy UKFs."""
    model, us, zs = synthetic_four_wheel_data(steps, 1)
    ours = _make_ours("dukf", 1, **BASELINE_EQUIVALENT)
    phi0, Pphi0 = ours.prior(PAPER_GUESS)
    base = FilterpyDualUKF(model, ours.param_names, DEFAULT_PARAMS.theta(model.param_names),
                           x0=INITIAL_STATE["four-wheel"], P0=np.eye(3), phi0=phi0[0], Pphi0=Pphi0[0],
                           Q=ours.Q[0], R=ours.R[0], Qphi=np.diag(ours.param_noise[0] ** 2))
    progress(f"  (a) dual UKF step, B=1: {steps} steps each, ours and filterpy")
    t_ours = _time_per_call(lambda i: ours.step(us[i % steps], zs[i % steps]), steps)
    t_base = _time_per_call(lambda i: base.step(us[i % steps, 0], zs[i % steps, 0]), steps)
    return {"dukf_step_s": t_ours, "filterpy_dual_ukf_step_s": t_base, "dukf_step_speedup": t_base / t_ours}


def bench_batch(batch: int = 1024, steps: int = 50, names=None, baseline_step_s: float | None = None,
                progress=print) -> dict:
    """(b): estimator-steps per second at ``batch`` for every estimator, vs the baseline's."""
    names = list(estimators.available() if names is None else names)
    _, us, zs = synthetic_four_wheel_data(steps + 1, batch, seed=1)
    out: dict = {"batch": batch}
    for name in names:
        progress(f"  (b) {name}: B={batch}, {steps} steps")
        est = _make_ours(name, batch)
        est.step(us[0], zs[0])      # untimed: loads a compiled kernel from the cache (start_times measures it)
        sec = _time_per_call(lambda i: est.step(us[i + 1], zs[i + 1]), steps, repeats=1)
        out[f"{name}_steps_per_s"] = batch / sec
        if baseline_step_s:
            out[f"{name}_batch_speedup"] = batch / sec * baseline_step_s
    return out


def bench_vector_env(num_envs: int = 256, steps: int = 200, progress=print) -> dict:
    """(c): native vector env against ``SyncVectorEnv`` of the same number of single envs."""
    import gymnasium as gym

    import vehicle_env  # noqa: F401  (registers the envs)

    progress(f"  (c) vector env: {num_envs} four-wheel vehicles, {steps} steps, native and SyncVectorEnv")
    rng = np.random.default_rng(0)
    results = {}
    for label, mode in (("native", "vector_entry_point"), ("sync", "sync")):
        env = gym.make_vec("FourWheelVehicle-v0", num_envs=num_envs, vectorization_mode=mode)
        env.reset(seed=0)
        actions = np.zeros((steps,) + env.action_space.shape)
        actions[..., :2] = 1e-3
        actions[..., 4] = 0.01 * rng.standard_normal((steps, num_envs))
        n = steps if label == "native" else max(steps // 10, 10)
        sec = _time_per_call(lambda i: env.step(actions[i % steps]), n, repeats=1)
        env.close()
        results[label] = num_envs / sec
    return {"vector_env_native_steps_per_s": results["native"], "vector_env_sync_steps_per_s": results["sync"],
            "vector_env_speedup": results["native"] / results["sync"], "vector_env_num_envs": num_envs}


#: estimators whose first run `start_times` measures (the built-ins with kernels; the -paper variants share theirs)
START_ESTIMATORS = ("dukf", "dekf", "jukf", "jekf", "pf-ukf")


def _kernel_files(cache: str) -> int:
    return sum(1 for _ in Path(cache).rglob("*.nbi"))


def start_times(names=START_ESTIMATORS, args=(), progress=print) -> dict:
    """Seconds from a fresh process to the end of ``vehicle-estimation run --json --estimator NAME`` (the default
    run: four-wheel, 60 s drive; ``args`` appended), with an empty kernel cache (what the first estimate after an
    install costs: the kernels compile) and again with that cache warm; wall and CPU (user + system of the
    process). Each estimator gets its own empty cache folder (``VEHICLE_ESTIMATION_CACHE``), so that none
    inherits kernels another compiled. Keys ``<name>_cold_start_s``, ``<name>_warm_start_s`` (and ``_cpu_s``),
    ``<name>_cold_start_kernels`` / ``_warm_start_kernels`` (kernel index files the run wrote: the warm run
    writes none); for the default estimator (``dukf``) also ``cold_start_s``, ``warm_start_s``."""
    out: dict = {}
    for name in names:
        with tempfile.TemporaryDirectory() as cache:
            env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "VEHICLE_ESTIMATION_NUMBA")}
            env["VEHICLE_ESTIMATION_CACHE"] = cache
            for label in ("cold", "warm"):
                progress(f"  start: vehicle-estimation run --estimator {name}, {label} kernel cache")
                before = _kernel_files(cache)
                c0, t0 = os.times(), time.perf_counter()
                subprocess.run([sys.executable, "-m", "estimators.cli", "run", "--json", "--estimator", name,
                                *args], env=env, capture_output=True, text=True, check=True)
                wall, c1 = time.perf_counter() - t0, os.times()
                out[f"{name}_{label}_start_s"] = wall
                out[f"{name}_{label}_start_cpu_s"] = (c1.children_user - c0.children_user) + \
                    (c1.children_system - c0.children_system)
                out[f"{name}_{label}_start_kernels"] = _kernel_files(cache) - before
    if "dukf" in names:     # the default run
        out["cold_start_s"], out["warm_start_s"] = out["dukf_cold_start_s"], out["dukf_warm_start_s"]
        out["cold_start_cpu_s"], out["warm_start_cpu_s"] = out["dukf_cold_start_cpu_s"], out["dukf_warm_start_cpu_s"]
    return out


#: the benchmark sweep: 16 drawn vehicles x 8 seeds x 2 prior offsets = 256 four-wheel runs of dukf
BENCH_SWEEP = {
    "name": "bench", "model": "four-wheel", "estimators": ["dukf"], "profiles": ["sine-steer"], "duration": 20.0,
    "seeds": 8, "vehicle_ranges": {"count": 16, "m": [1200.0, 2200.0], "Cx": [1.0e5, 2.0e5],
                                   "Cy": [3.0e4, 8.0e4]},
    "vary": {"init_scale": [0.8, 1.2]},
}


def _single_run_argv(spec, run) -> list[str]:
    """``vehicle-estimation run --json`` arguments of one sweep run (same settings and seed)."""
    from vehicle_env.params import VehicleParams

    true = dict(run.params)
    vp = VehicleParams.from_any(true)
    scale = run.axis_values.get("init_scale", 1.0)
    init = ",".join(f"{n}={scale * getattr(vp, n)!r}" for n in spec.estimate)
    return ["run", "--json", "--model", spec.model, "--estimator", run.estimator, "--profile", run.profile,
            "--true", ",".join(f"{n}={v!r}" for n, v in true.items()), "--init", init,
            "--duration", repr(spec.duration), "--seed", str(run.seed), "--sensor", spec.sensor]


def _proc_status_mb(field: str) -> float:
    """``VmRSS`` / ``VmHWM`` of this process from ``/proc/self/status`` in MB (Linux; NaN elsewhere). ``VmHWM``
    is the peak of this process image (``getrusage``'s maxrss would include the parent's at fork)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith(field + ":"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def _task_memory(task) -> tuple[float, float]:
    """In a fresh worker process: ``(RSS after the imports, peak RSS after running the task)``, MB."""
    from estimators.sweep.execute import run_task
    from estimators.sweep.store import row_schema  # noqa: F401  (the worker's imports, before the baseline)

    before = _proc_status_mb("VmRSS")
    res = run_task(task)
    if res.n_failed:
        raise RuntimeError(f"memory benchmark: {res.n_failed} runs failed")
    return before, _proc_status_mb("VmHWM")


def bench_sweep_scale(n_runs: int = 10**6, progress=print) -> dict:
    """What a sweep of ``n_runs`` costs the driver (planning time and memory) and what traces cost on disk.

    Planning: 1000 drawn vehicles x (``n_runs`` / 4000) seeds x 2 x 2 axis values, one estimator and profile,
    in batches of 256; memory is the growth of this process's RSS (the plan is kept alive until measured).
    Traces: 8 four-wheel runs of 20 s with ``traces = true`` (0.1 s samples), Parquet bytes per run.
    """
    import gc
    import tempfile

    from estimators.sweep import parse_spec, run_sweep
    from estimators.sweep.plan import plan_tasks

    seeds = max(1, n_runs // 4000)
    spec = parse_spec({"model": "four-wheel", "estimators": ["dukf"], "profiles": ["sine-steer"], "duration": 30.0,
                       "seeds": seeds, "vehicle_ranges": {"count": 1000, "m": [1000.0, 2200.0]},
                       "vary": {"init_scale": [0.8, 1.2], "measurement_noise_scale": [1.0, 3.0]}})
    progress(f"  (e) planning a sweep of {spec.run_count} runs")
    gc.collect()
    rss0 = _proc_status_mb("VmRSS")
    t0 = time.perf_counter()
    tasks = plan_tasks(spec, workers=100)
    plan_s = time.perf_counter() - t0
    plan_mb = _proc_status_mb("VmRSS") - rss0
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


def bench_sweep(quick: bool = False, ray: bool = True, singles: int | None = None, repeats: int = 2,
                progress=print) -> dict:
    """(e): the sweep :data:`BENCH_SWEEP` batched (1 and 2 workers, Ray) against its runs one at a time.

    The single-run path is timed on ``singles`` of the 256 runs (every ``256 / singles``-th, default 32;
    each run's cost does not depend on the others) and scaled to all of them. The sweeps are timed
    ``repeats`` times, interleaved, and the fastest kept (the cold Ray start once).
    """
    import contextlib
    import io
    import tempfile

    from estimators.cli import main as cli_main
    from estimators.sweep import parse_spec, run_sweep
    from estimators.sweep.plan import expand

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
            import os

            import pandas as pd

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

        # interleaved repeats, the fastest of each kept: the machine may be shared with other jobs
        one, two = [], []
        for i in range(repeats):
            one.append(timed(f"1 worker, repeat {i + 1}", workers=1))
            two.append(timed(f"2 workers, repeat {i + 1}", workers=2))
        (out["sweep_1_worker_s"], out["sweep_1_worker_cpu_s"]) = min(one)
        (out["sweep_2_workers_s"], out["sweep_2_workers_cpu_s"]) = min(two)
        out["sweep_repeats"] = repeats
        # CPU time does not depend on other jobs: two workers on two idle cores could at best give this speedup
        out["sweep_workers_cpu_bound"] = 2.0 * out["sweep_1_worker_cpu_s"] / out["sweep_2_workers_cpu_s"]
        if ray:
            try:
                import ray as ray_mod
            except ImportError:
                ray_mod = None
                progress("  (e) Ray is not installed: no sweep_ray_overhead")
            if ray_mod is not None:
                out["sweep_ray_cold_s"] = timed("ray starting its instance", executor="ray", workers=2)[0]
                ray_mod.init(num_cpus=2, include_dashboard=False, logging_level="ERROR")
                try:
                    out["sweep_ray_s"] = min(timed(f"ray instance running, repeat {i + 1}", executor="ray",
                                                   workers=2)[0] for i in range(repeats))
                finally:
                    ray_mod.shutdown()
                out["sweep_ray_overhead"] = out["sweep_ray_s"] / out["sweep_2_workers_s"] - 1.0
                out["sweep_ray_overhead_with_startup"] = out["sweep_ray_cold_s"] / out["sweep_2_workers_s"] - 1.0
        files = list((Path(tmp) / "1_worker_repeat_1" / "runs").glob("*.parquet"))
        out["sweep_bytes_per_row"] = sum(f.stat().st_size for f in files) / n
        out["sweep_batch_files_1_worker"] = len(files)
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from estimators.sweep.plan import plan_tasks

    task = plan_tasks(spec, batch_size=n, workers=1)[0]
    progress(f"  (e) memory of one task of {task.size} runs in a fresh worker process")
    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
        base, peak = pool.submit(_task_memory, task).result()
    out.update(sweep_worker_base_rss_mb=base, sweep_task_peak_rss_mb=peak, sweep_task_runs=task.size)
    out.update(bench_sweep_scale(progress=progress))
    picks = all_runs[:: max(1, n // k)][:k]
    progress(f"  (e) the single-run path (vehicle-estimation run --json): {len(picks)} of the {n} runs")
    t0 = time.perf_counter()
    for r in picks:
        with contextlib.redirect_stdout(io.StringIO()):
            if cli_main(_single_run_argv(spec, r)) != 0:
                raise RuntimeError(f"benchmark single run {r.run_id} failed")
    per_run = (time.perf_counter() - t0) / len(picks)
    out.update(sweep_single_run_s=per_run, sweep_single_runs_timed=len(picks),
               sweep_singles_total_s=per_run * n,
               sweep_batching_speedup=per_run * n / out["sweep_1_worker_s"],
               sweep_workers_speedup=out["sweep_1_worker_s"] / out["sweep_2_workers_s"])
    return out


def bench_excitation_vector(num_envs: int = 256, steps: int = 40, progress=print) -> dict:
    """(f): the native vector excitation task (estimator batched inside) against ``SyncVectorEnv`` of
    ``num_envs`` single task envs (one B = 1 estimator each)."""
    import gymnasium as gym

    progress(f"  (f) VehicleExcitation-v0: {num_envs} envs, native vector task and SyncVectorEnv")
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, num_envs, 2)).astype(np.float32)
    results = {}
    for label, mode in (("native", "vector_entry_point"), ("sync", "sync")):
        env = gym.make_vec("VehicleExcitation-v0", num_envs=num_envs, vectorization_mode=mode)
        env.reset(seed=0)
        n = steps if label == "native" else max(steps // 8, 3)
        sec = _time_per_call(lambda i: env.step(actions[i % steps]), n, repeats=1)
        env.close()
        results[label] = num_envs / sec
    return {"excitation_native_steps_per_s": results["native"], "excitation_sync_steps_per_s": results["sync"],
            "excitation_vector_speedup": results["native"] / results["sync"], "excitation_num_envs": num_envs}


def run_bench(batch: int = 1024, quick: bool = False, progress=print, compile_time: bool = True,
              sweep: bool = True) -> dict:
    steps_a, steps_b, steps_c = (60, 10, 40) if quick else (300, 50, 200)
    res = bench_dual_step(steps_a, progress)
    res.update(bench_batch(batch, steps_b, baseline_step_s=res["filterpy_dual_ukf_step_s"], progress=progress))
    res.update(bench_vector_env(256, steps_c, progress))
    if compile_time:
        res.update(start_times(progress=progress))
    if sweep:
        res.update(bench_sweep(quick=quick, progress=progress))
    res.update(bench_excitation_vector(256, 16 if quick else 40, progress))
    # (d) last: importing JAX starts its threads, and a later fork (the sweeps' process pool, the compile-time
    # subprocesses) would warn of a possible deadlock
    from .peers import bench_dynamax, peers_available

    skipped = peers_available()
    if skipped:
        res["dynamax_skipped"] = skipped
        progress("  " + skipped)
    else:
        res.update(bench_dynamax(steps=600 if quick else 6000, batch=batch, batch_steps=5 if quick else 20,
                                 online_steps=200 if quick else 1000, progress=progress, cold_start=compile_time))
        if "cold_start_s" in res and "dynamax_cold_start_s" in res:
            res["cold_start_ratio"] = res["dynamax_cold_start_s"] / res["cold_start_s"]
    return res


TARGETS = {"dukf_step_speedup": 20.0, "dukf_batch_speedup": 100.0, "vector_env_speedup": 50.0,
           "dynamax_step_ratio": 2.0, "dynamax_batch_ratio": 1.5, "dynamax_sequence_ratio": 1.0,
           "sweep_batching_speedup": 20.0, "sweep_workers_speedup": 1.6,
           "excitation_vector_speedup": 20.0, "cold_start_ratio": 0.5}
#: targets that are upper bounds (seconds for the starts: the default run's, and every other estimator's first run)
MAX_TARGETS = {"sweep_ray_overhead": 0.25, "cold_start_s": 15.0, "warm_start_s": 3.0,
               **{f"{n}_cold_start_s": 20.0 for n in START_ESTIMATORS if n != "dukf"}}


def missed_targets(res: dict) -> list[str]:
    """The measured keys of ``res`` that miss their target."""
    low = [k for k, v in TARGETS.items() if k in res and res[k] < v]
    high = [k for k, v in MAX_TARGETS.items() if k in res and res[k] > v]
    return low + high


def format_table(res: dict) -> str:
    lines = ["| measure | ours | baseline | ratio | target |", "|---|---|---|---|---|"]
    lines.append(f"| (a) dual UKF step, B=1 | {res['dukf_step_s'] * 1e6:.0f} µs | "
                 f"{res['filterpy_dual_ukf_step_s'] * 1e6:.0f} µs (2 filterpy UKFs) | "
                 f"{res['dukf_step_speedup']:.1f}x | ≥ {TARGETS['dukf_step_speedup']:.0f}x |")
    base_sps = 1.0 / res["filterpy_dual_ukf_step_s"]
    for key, val in res.items():
        name = key[: -len("_steps_per_s")]
        if key.endswith("_steps_per_s") and name + "_batch_speedup" in res:   # estimators only
            target = f"≥ {TARGETS['dukf_batch_speedup']:.0f}x" if name == "dukf" else ""
            lines.append(f"| (b) {name} estimator-steps/s, B={res['batch']} | {val:,.0f} | {base_sps:,.0f} | "
                         f"{res.get(name + '_batch_speedup', float('nan')):.0f}x | {target} |")
    lines.append(f"| (c) env-steps/s, {res['vector_env_num_envs']} vehicles | {res['vector_env_native_steps_per_s']:,.0f} "
                 f"(native) | {res['vector_env_sync_steps_per_s']:,.0f} (SyncVectorEnv) | "
                 f"{res['vector_env_speedup']:.0f}x | ≥ {TARGETS['vector_env_speedup']:.0f}x |")
    if "dynamax_step_ratio" in res:
        for key, label, ours, dyn in (
                ("dynamax_step_ratio", "(d) joint UKF online, B=1, per step", "ours_jukf_step_s", "dynamax_step_s"),
                ("dynamax_batch_ratio", f"(d) joint UKF batched, B={res['dynamax_batch']}, per step",
                 "ours_jukf_batch_step_s", "dynamax_batch_step_s"),
                ("dynamax_sequence_ratio", "(d) joint UKF offline sequence, B=1, per step",
                 "ours_jukf_sequence_step_s", "dynamax_sequence_step_s")):
            spread = (f" (median of {res['dynamax_batch_repeats']}, {res[key + '_min']:.2f}-{res[key + '_max']:.2f})"
                      if key + "_min" in res else "")
            lines.append(f"| {label} | {_fmt_s(res[ours])} | {_fmt_s(res[dyn])} (dynamax) | {res[key]:.2f}x{spread} | "
                         f"≥ {TARGETS[key]:g}x |")
        lines.append(f"| (d) estimates, ours vs dynamax | | | max rel. diff {res['dynamax_max_rel_diff']:.1e} | ≤ 1e-6 |")
    elif "dynamax_skipped" in res:
        lines.append(f"| (d) {res['dynamax_skipped']} | | | | |")
    if "cold_start_s" in res:
        peer = (f"{res['dynamax_cold_start_s']:.1f} s (dynamax: a fresh process to its first jitted 6000-step filter)"
                if "dynamax_cold_start_s" in res else "")
        ratio = f"{res['cold_start_ratio']:.2f}x" if "cold_start_ratio" in res else ""
        lines.append(f"| first estimate: the default run in a fresh process, empty kernel cache | "
                     f"{res['cold_start_s']:.1f} s (CPU {res['cold_start_cpu_s']:.1f} s) | {peer} | {ratio} | "
                     f"≤ {MAX_TARGETS['cold_start_s']:g} s; ≥ {TARGETS['cold_start_ratio']:g}x |")
        lines.append(f"| the default run, warm kernel cache | {res['warm_start_s']:.1f} s (CPU {res['warm_start_cpu_s']:.1f} s)"
                     f" | | | ≤ {MAX_TARGETS['warm_start_s']:g} s |")
    for name in START_ESTIMATORS:
        if name != "dukf" and f"{name}_cold_start_s" in res:
            lines.append(f"| first `run --estimator {name}`: empty / warm kernel cache | "
                         f"{res[f'{name}_cold_start_s']:.1f} s / {res[f'{name}_warm_start_s']:.1f} s (CPU "
                         f"{res[f'{name}_cold_start_cpu_s']:.1f} s / {res[f'{name}_warm_start_cpu_s']:.1f} s) | | | "
                         f"≤ {MAX_TARGETS[f'{name}_cold_start_s']:g} s cold |")
    if "sweep_batching_speedup" in res:
        n = res["sweep_runs"]
        lines.append(f"| (e) sweep of {n} runs, 1 worker | {res['sweep_1_worker_s']:.1f} s | "
                     f"{res['sweep_singles_total_s']:.0f} s ({n} single runs; {res['sweep_single_run_s']:.2f} s "
                     f"each, timed on {res['sweep_single_runs_timed']}) | {res['sweep_batching_speedup']:.0f}x | "
                     f"≥ {TARGETS['sweep_batching_speedup']:.0f}x |")
        lines.append(f"| (e) sweep: result row size, task memory | {res['sweep_bytes_per_row']:.0f} B/row (Parquet) | | "
                     f"peak RSS {res['sweep_task_peak_rss_mb']:.0f} MB for {res['sweep_task_runs']} runs (worker "
                     f"{res['sweep_worker_base_rss_mb']:.0f} MB before) | |")
        lines.append(f"| (e) sweep, 2 workers | {res['sweep_2_workers_s']:.1f} s | {res['sweep_1_worker_s']:.1f} s "
                     f"(1 worker) | {res['sweep_workers_speedup']:.2f}x | ≥ {TARGETS['sweep_workers_speedup']:.1f}x |")
        lines.append(f"| (e) sweep, CPU time 2 workers / 1 | {res['sweep_2_workers_cpu_s']:.1f} s | "
                     f"{res['sweep_1_worker_cpu_s']:.1f} s | at best {res['sweep_workers_cpu_bound']:.2f}x on 2 idle "
                     f"cores | |")
    if "sweep_plan_s" in res:
        lines.append(f"| (e) planning a sweep of {res['sweep_plan_runs']:,} runs | {res['sweep_plan_s']:.1f} s, "
                     f"{res['sweep_plan_mb']:.0f} MB ({res['sweep_plan_tasks']} batches) | | | |")
        lines.append(f"| (e) traces per run ({res['sweep_trace_samples_per_run']} samples) | "
                     f"{res['sweep_trace_bytes_per_run'] / 1e3:.0f} kB (Parquet) | | | |")
    if "sweep_ray_overhead" in res:
        lines.append(f"| (e) sweep on Ray, 2 CPUs, instance running | {res['sweep_ray_s']:.1f} s | "
                     f"{res['sweep_2_workers_s']:.1f} s (local pool, 2 workers) | "
                     f"{100 * res['sweep_ray_overhead']:+.0f} % | ≤ +{100 * MAX_TARGETS['sweep_ray_overhead']:.0f} % |")
        lines.append(f"| (e) sweep on Ray, starting its instance | {res['sweep_ray_cold_s']:.1f} s | "
                     f"{res['sweep_2_workers_s']:.1f} s | {100 * res['sweep_ray_overhead_with_startup']:+.0f} % | |")
    if "excitation_vector_speedup" in res:
        lines.append(f"| (f) excitation task env-steps/s, {res['excitation_num_envs']} envs (estimator inside) | "
                     f"{res['excitation_native_steps_per_s']:,.0f} (native) | {res['excitation_sync_steps_per_s']:,.0f} "
                     f"(SyncVectorEnv) | {res['excitation_vector_speedup']:.0f}x | "
                     f"≥ {TARGETS['excitation_vector_speedup']:.0f}x |")
    return "\n".join(lines)


def _fmt_s(sec: float) -> str:
    return f"{sec * 1e3:.2f} ms" if sec >= 1e-3 else f"{sec * 1e6:.1f} µs"
