"""The targets of ``vehicle-estimation bench`` and its table."""

from __future__ import annotations

from .start import START_ESTIMATORS

__all__ = ["TARGETS", "MAX_TARGETS", "missed_targets", "format_table"]


TARGETS = {"dukf_step_speedup": 20.0, "dukf_batch_speedup": 100.0, "vector_env_speedup": 50.0,
           "dynamax_step_ratio": 2.0, "dynamax_batch_ratio": 1.5, "dynamax_sequence_ratio": 1.0,
           "sweep_batching_speedup": 20.0, "sweep_parallel_efficiency": 0.8,
           "excitation_vector_speedup": 20.0, "cold_start_ratio": 0.5}
#: targets that are upper bounds (seconds for the starts: the default run's, and every other estimator's first run)
MAX_TARGETS = {"sweep_ray_overhead": 0.25, "cold_start_s": 15.0, "warm_start_s": 3.0,
               **{f"{n}_cold_start_s": 20.0 for n in START_ESTIMATORS if n != "dukf"},
               "jukf_mf_step_ratio": 1.5, "jukf_mf_batch_step_ratio": 1.5}
#: (g)'s rows: the variant's key and what it adds to the classic linear-tyre joint UKF (estimating m, Cx, Cy)
_REALISTIC_ROWS = (("mf", "Magic-Formula tyres"), ("mf_params", "Magic-Formula, mu and offsets b_r, b_delta estimated"),
                   ("mf_latent", "the same with the latent input (5 noisy channels)"))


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
        lines.append(f"| first estimate: the default run in a fresh process, empty kernel cache (`--backend auto`: the "
                     f"numpy reference) | {res['cold_start_s']:.1f} s (CPU {res['cold_start_cpu_s']:.1f} s) | {peer} | "
                     f"{ratio} | ≤ {MAX_TARGETS['cold_start_s']:g} s; ≥ {TARGETS['cold_start_ratio']:g}x |")
        if "cold_compile_s" in res:
            lines.append(f"| the same with `--backend numba` (the kernels compile in the run) | "
                         f"{res['cold_compile_s']:.1f} s (CPU {res['cold_compile_cpu_s']:.1f} s) | | | |")
        lines.append(f"| the default run, warm kernel cache | {res['warm_start_s']:.1f} s (CPU {res['warm_start_cpu_s']:.1f} s)"
                     f" | | | ≤ {MAX_TARGETS['warm_start_s']:g} s |")
    for name in START_ESTIMATORS:
        if name != "dukf" and f"{name}_cold_start_s" in res:
            comp = (f"{res[f'{name}_cold_compile_s']:.1f} s / " if f"{name}_cold_compile_s" in res else "")
            comp_cpu = (f"{res[f'{name}_cold_compile_cpu_s']:.1f} s / " if f"{name}_cold_compile_s" in res else "")
            what = "empty kernel cache / the same, `--backend numba` / warm" if comp else "empty / warm kernel cache"
            lines.append(f"| first `run --estimator {name}`: {what} | "
                         f"{res[f'{name}_cold_start_s']:.1f} s / {comp}{res[f'{name}_warm_start_s']:.1f} s (CPU "
                         f"{res[f'{name}_cold_start_cpu_s']:.1f} s / {comp_cpu}{res[f'{name}_warm_start_cpu_s']:.1f} s)"
                         f" | | | ≤ {MAX_TARGETS[f'{name}_cold_start_s']:g} s cold |")
    if "sweep_batching_speedup" in res:
        n = res["sweep_runs"]
        lines.append(f"| (e) sweep of {n} runs, 1 worker | {res['sweep_1_worker_s']:.1f} s | "
                     f"{res['sweep_singles_total_s']:.0f} s ({n} single runs; {res['sweep_single_run_s']:.2f} s "
                     f"each, timed on {res['sweep_single_runs_timed']}) | {res['sweep_batching_speedup']:.0f}x | "
                     f"≥ {TARGETS['sweep_batching_speedup']:.0f}x |")
        lines.append(f"| (e) sweep: result row size, task memory | {res['sweep_bytes_per_row']:.0f} B/row (Parquet) | | "
                     f"peak RSS {res['sweep_task_peak_rss_mb']:.0f} MB for {res['sweep_task_runs']} runs (worker "
                     f"{res['sweep_worker_base_rss_mb']:.0f} MB before) | |")
        lines += _scaling_rows(res)
    if "sweep_plan_s" in res:
        lines.append(f"| (e) planning a sweep of {res['sweep_plan_runs']:,} runs | {res['sweep_plan_s']:.1f} s, "
                     f"{res['sweep_plan_mb']:.0f} MB ({res['sweep_plan_tasks']} batches) | | | |")
        lines.append(f"| (e) traces per run ({res['sweep_trace_samples_per_run']} samples) | "
                     f"{res['sweep_trace_bytes_per_run'] / 1e3:.0f} kB (Parquet) | | | |")
    if "sweep_ray_overhead" in res:
        N, local = res.get("sweep_scaling_workers", 2), res.get("sweep_n_workers_s", res.get("sweep_2_workers_s"))
        lines.append(f"| (e) sweep on Ray, {N} CPUs, instance running | {res['sweep_ray_s']:.1f} s | "
                     f"{local:.1f} s (local pool, {N} workers) | "
                     f"{100 * res['sweep_ray_overhead']:+.0f} % | ≤ +{100 * MAX_TARGETS['sweep_ray_overhead']:.0f} % |")
        lines.append(f"| (e) sweep on Ray, starting its instance | {res['sweep_ray_cold_s']:.1f} s | "
                     f"{local:.1f} s | {100 * res['sweep_ray_overhead_with_startup']:+.0f} % | |")
    if "excitation_vector_speedup" in res:
        lines.append(f"| (f) excitation task env-steps/s, {res['excitation_num_envs']} envs (estimator inside) | "
                     f"{res['excitation_native_steps_per_s']:,.0f} (native) | {res['excitation_sync_steps_per_s']:,.0f} "
                     f"(SyncVectorEnv) | {res['excitation_vector_speedup']:.0f}x | "
                     f"≥ {TARGETS['excitation_vector_speedup']:.0f}x |")
    lines += _realistic_rows(res)
    return "\n".join(lines)


def _realistic_rows(res: dict) -> list[str]:
    """(g): the joint UKF's step with the realistic world's options against the classic linear-tyre step."""
    rows = []
    for tag in ("", "batch_"):
        if f"jukf_linear_{tag}step_s" not in res:
            continue
        B = res.get(f"jukf_{tag}step_batch", 1)
        for key, what in _REALISTIC_ROWS:
            k = f"jukf_{key}_{tag}step_ratio"
            if k not in res:
                continue
            lo, hi = res.get(k + "_spread", (float("nan"), float("nan")))
            target = f"≤ {MAX_TARGETS[k]:g}x" if k in MAX_TARGETS else ""
            rows.append(f"| (g) joint UKF step, B={B}: {what} | {_fmt_s(res[f'jukf_{key}_{tag}step_s'])} CPU | "
                        f"{_fmt_s(res[f'jukf_linear_{tag}step_s'])} (linear tyres) | {res[k]:.2f}x ({lo:.2f}-{hi:.2f}) "
                        f"| {target} |")
    return rows


def _scaling_rows(res: dict) -> list[str]:
    """(e)'s scaling rows; a file of an earlier bench (2 workers against 1 worker on all threads) gets its row."""
    if "sweep_parallel_efficiency" not in res:
        return [f"| (e) sweep, 2 workers | {res['sweep_2_workers_s']:.1f} s | {res['sweep_1_worker_s']:.1f} s "
                f"(1 worker on every thread) | {res['sweep_workers_speedup']:.2f}x | |"]
    N, n = res["sweep_scaling_workers"], res["sweep_runs"]
    spread = (f"median of {res['sweep_repeats']}, {res['sweep_parallel_efficiency_min']:.2f}-"
              f"{res['sweep_parallel_efficiency_max']:.2f}")
    return [f"| (e) sweep throughput, {N} workers / {N} x 1 worker (one thread each) | "
            f"{res['sweep_throughput_n_runs_s']:.0f} runs/s | {res['sweep_throughput_1_runs_s']:.0f} runs/s (1 worker) "
            f"| efficiency {res['sweep_parallel_efficiency']:.2f} ({spread}) | "
            f"≥ {TARGETS['sweep_parallel_efficiency']:g} |",
            f"| (e) sweep CPU time, 1 worker / {N} workers | {res['sweep_1_worker_cpu_s']:.1f} s | "
            f"{res['sweep_n_workers_cpu_s']:.1f} s | efficiency {res['sweep_parallel_efficiency_cpu']:.2f} (the work "
            f"the workers add; other jobs do not change it) | |",
            f"| (e) sweep, 1 process on {N} threads | {res['sweep_threads_s']:.1f} s | {res['sweep_1_worker_s']:.1f} s "
            f"(1 worker, 1 thread) | {res['sweep_threads_speedup']:.2f}x ({N} processes: "
            f"{res['sweep_workers_speedup']:.2f}x; {n} runs) | |"]


def _fmt_s(sec: float) -> str:
    return f"{sec * 1e3:.2f} ms" if sec >= 1e-3 else f"{sec * 1e6:.1f} µs"
