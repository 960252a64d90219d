"""``vehicle-estimation bench``: our batched filters and vector env against the filterpy / Gymnasium baselines.

Everything is measured in the same process on the current machine, and reported
as ratios (the parts' modules say what each measures):

(a) ``dukf_step_speedup``, (b) ``<name>_batch_speedup``, (c) ``vector_env_speedup``,
(f) ``excitation_vector_speedup``, (g) ``jukf_mf_step_ratio`` (the realistic-world options' cost per step):
:mod:`estimators.apps.bench.speed`;
(d) ``dynamax_step_ratio``, ``dynamax_batch_ratio``, ``dynamax_sequence_ratio``: the joint UKF against
    dynamax (JAX) in three modes (:mod:`estimators.apps.bench.peers`), when the ``peers`` extra is installed;
(e) sweeps (:mod:`estimators.apps.bench.sweeps`, the sweep of 256 runs ``BENCH_SWEEP``): batched against the
    same runs one at a time, 2 workers against 1, Ray against the local pool.

Also reported (:mod:`estimators.apps.bench.start`): ``cold_start_s``, ``cold_compile_s`` and ``warm_start_s``, the default
``vehicle-estimation run`` (four-wheel, dukf, 60 s drive) in a fresh process with an empty kernel cache (the
first estimate after an install: ``--backend auto``, the numpy reference while the kernels are not cached;
``cold_compile_s`` the same with ``--backend numba``, the kernels compile in the run) and with the cache warm,
the same for each built-in estimator with kernels; with the ``peers`` extra ``dynamax_cold_start_s`` (a fresh process to the same joint
UKF's first jitted filter over a 6000-step sequence, :func:`estimators.apps.bench.peers.dynamax_cold_start`)
and ``cold_start_ratio`` = dynamax's / ours. The targets and the table: :mod:`estimators.apps.bench.report`.
"""

from __future__ import annotations

from typing import Callable

from .peers import bench_dynamax, peers_available
from .speed import bench_batch, bench_dual_step, bench_excitation_vector, bench_realistic_step, bench_vector_env
from .start import start_times
from .sweeps import bench_sweep

__all__ = ["run_bench"]


def run_bench(batch: int = 1024, quick: bool = False, progress=print, compile_time: bool = True,
              sweep: bool = True, run_cli: Callable[[list], int] | None = None) -> dict:
    """Every part; ``run_cli`` (the command line's ``main``, needed with ``sweep``) times the single-run path."""
    steps_a, steps_b, steps_c = (60, 10, 40) if quick else (300, 50, 200)
    res = bench_dual_step(steps_a, progress)
    res.update(bench_batch(batch, steps_b, baseline_step_s=res["filterpy_dual_ukf_step_s"], progress=progress))
    res.update(bench_realistic_step(steps=60 if quick else 200, repeats=3 if quick else 5, progress=progress))
    res.update(bench_vector_env(256, steps_c, progress))
    if compile_time:
        res.update(start_times(progress=progress))
    if sweep:
        res.update(bench_sweep(run_cli, quick=quick, progress=progress))
    res.update(bench_excitation_vector(256, 16 if quick else 40, progress))
    # (d) last: importing JAX starts its threads, and a later fork (the sweeps' process pool, the compile-time
    # subprocesses) would warn of a possible deadlock (peers imports JAX only when it runs)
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
