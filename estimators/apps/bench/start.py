"""The start of ``vehicle-estimation bench``: the default run (and each estimator's first run) in a fresh process
with an empty and a warm kernel cache (``cold_start_s``, ``warm_start_s``)."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["START_ESTIMATORS", "start_times"]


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
                subprocess.run([sys.executable, "-m", "estimators.apps.cli", "run", "--json", "--estimator", name,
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
