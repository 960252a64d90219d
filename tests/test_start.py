"""``bench``'s start measurements: a cold run compiles its kernels into an empty cache folder, the warm run reads
them (writes none); dynamax's cold start in a fresh process (with the ``peers`` extra)."""

from __future__ import annotations

import math

import pytest

from estimators.kernels import AVAILABLE
from estimators.apps.bench.report import MAX_TARGETS, TARGETS, format_table, missed_targets
from estimators.apps.bench.start import start_times
from estimators.apps.bench.peers import peers_available

pytestmark = pytest.mark.skipif(not AVAILABLE, reason="numba not installed")


def test_start_times_measure_the_tier_the_compile_and_a_warm_run():
    res = start_times(names=("pf-ukf",), args=["--duration", "1"], progress=lambda m: None)
    # the first run in the empty folder: the numpy reference, nothing compiled (the background compile is off)
    assert res["pf-ukf_cold_start_backend"] == "numpy" and res["pf-ukf_cold_start_kernels"] == 0
    # --backend numba: the kernels compile into the folder; the warm run reads them (writes none)
    assert res["pf-ukf_cold_compile_backend"] == "numba" and res["pf-ukf_cold_compile_kernels"] >= 4
    assert res["pf-ukf_warm_start_backend"] == "numba" and res["pf-ukf_warm_start_kernels"] == 0
    for label in ("cold_start", "cold_compile", "warm_start"):
        for key in (f"pf-ukf_{label}_s", f"pf-ukf_{label}_cpu_s"):
            assert math.isfinite(res[key]) and res[key] > 0, (key, res)
    assert "cold_start_s" not in res                        # the default run's keys: dukf's
    assert MAX_TARGETS["cold_start_s"] == 15.0 and MAX_TARGETS["warm_start_s"] == 3.0
    assert MAX_TARGETS["pf-ukf_cold_start_s"] == 20.0 and TARGETS["cold_start_ratio"] == 0.5
    assert missed_targets({"cold_start_s": 16.0, "warm_start_s": 2.0, "cold_start_ratio": 0.4}) == \
        ["cold_start_ratio", "cold_start_s"]


def test_the_start_rows_of_the_table():
    res = {"dukf_step_s": 4e-5, "filterpy_dual_ukf_step_s": 2e-3, "dukf_step_speedup": 50.0, "batch": 1024,
           "vector_env_num_envs": 256, "vector_env_native_steps_per_s": 1e6, "vector_env_sync_steps_per_s": 1e4,
           "vector_env_speedup": 100.0, "cold_start_s": 12.3, "cold_start_cpu_s": 11.9, "warm_start_s": 2.5,
           "warm_start_cpu_s": 2.4, "dynamax_cold_start_s": 7.5, "cold_start_ratio": 7.5 / 12.3,
           "jekf_cold_start_s": 14.0, "jekf_warm_start_s": 2.6, "jekf_cold_start_cpu_s": 13.0,
           "jekf_warm_start_cpu_s": 2.5, "cold_compile_s": 40.2, "cold_compile_cpu_s": 39.0,
           "pf-ukf_cold_start_s": 9.0, "pf-ukf_cold_compile_s": 30.0, "pf-ukf_warm_start_s": 8.0,
           "pf-ukf_cold_start_cpu_s": 8.5, "pf-ukf_cold_compile_cpu_s": 29.0, "pf-ukf_warm_start_cpu_s": 7.5}
    table = format_table(res)
    assert "| 12.3 s (CPU 11.9 s) | 7.5 s (dynamax" in table and "| 0.61x |" in table
    assert "`--backend numba` (the kernels compile in the run) | 40.2 s (CPU 39.0 s) |" in table
    assert "first `run --estimator jekf`: empty / warm kernel cache | 14.0 s / 2.6 s" in table
    assert ("first `run --estimator pf-ukf`: empty kernel cache / the same, `--backend numba` / warm | "
            "9.0 s / 30.0 s / 8.0 s (CPU 8.5 s / 29.0 s / 7.5 s)") in table


@pytest.mark.skipif(peers_available() is not None, reason=str(peers_available()))
def test_dynamax_cold_start_runs_in_a_fresh_process():
    from estimators.apps.bench.peers import dynamax_cold_start

    res = dynamax_cold_start(steps=200, progress=lambda m: None)
    assert res["dynamax_cold_start_s"] > res["dynamax_cold_start_first_filter_s"] > 0
    assert res["dynamax_cold_start_import_s"] > 0
