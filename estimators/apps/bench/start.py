"""The start of ``vehicle-estimation bench``: the default run (and each estimator's first run) in a fresh process
with an empty kernel cache (``cold_start_s``: ``--backend auto``, the numpy reference while the kernels are not
cached; ``cold_compile_s``: ``--backend numba``, the kernels compile) and with a warm one (``warm_start_s``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from estimators.kernels.cache import BACKGROUND_ENV

__all__ = ["START_ESTIMATORS", "start_times"]


#: estimators whose first run `start_times` measures (the built-ins with kernels; the -paper variants share theirs)
START_ESTIMATORS = ("dukf", "dekf", "jukf", "jekf", "pf-ukf")


def _kernel_files(cache: str) -> int:
    return sum(1 for _ in Path(cache).rglob("*.nbi"))


#: the three runs of each estimator, in order, in one cache folder that starts empty: ``--backend auto`` with no
#: kernels cached (the tier: what a new user's first run costs; its background compile off, so that it does not
#: load the machine), ``--backend numba`` into the still empty cache (the full compile, in-process), then
#: ``--backend auto`` again with the kernels cached
_LABELS = (("cold", "auto"), ("compile", "numba"), ("warm", "auto"))


def start_times(names=START_ESTIMATORS, args=(), progress=print) -> dict:
    """Seconds from a fresh process to the end of ``vehicle-estimation run --json --estimator NAME`` (the default
    run: four-wheel, 60 s drive; ``args`` appended), three times in a cache folder of its own that starts empty
    (``VEHICLE_ESTIMATION_CACHE``, so that no estimator inherits kernels another compiled): ``cold`` (``--backend
    auto`` with no kernels cached: the numpy reference while the kernels would compile in the background, which
    is turned off here), ``compile`` (``--backend numba``: the kernels compile in the run) and ``warm`` (``auto``
    with the kernels cached); wall and CPU (user + system of the process). Keys ``<name>_<label>_start_s`` (and
    ``_cpu_s``, ``_kernels``: kernel index files the run wrote, ``_backend``: the JSON's backend) with ``cold``,
    ``warm`` and, for the compile, ``<name>_cold_compile_s`` (``_cpu_s``, ``_kernels``); for the default estimator
    (``dukf``) also ``cold_start_s``, ``cold_compile_s``, ``warm_start_s`` (and their ``_cpu_s``)."""
    out: dict = {}
    for name in names:
        with tempfile.TemporaryDirectory() as cache:
            env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "VEHICLE_ESTIMATION_NUMBA")}
            env.update({"VEHICLE_ESTIMATION_CACHE": cache, BACKGROUND_ENV: "0"})
            for label, backend in _LABELS:
                progress(f"  start: vehicle-estimation run --estimator {name} --backend {backend}, "
                         f"{'empty' if label != 'warm' else 'warm'} kernel cache")
                before = _kernel_files(cache)
                c0, t0 = os.times(), time.perf_counter()
                r = subprocess.run([sys.executable, "-m", "estimators.apps.cli", "run", "--json", "--estimator", name,
                                    "--backend", backend, *args], env=env, capture_output=True, text=True,
                                   check=True)
                wall, c1 = time.perf_counter() - t0, os.times()
                key = f"{name}_cold_compile" if label == "compile" else f"{name}_{label}_start"
                out[f"{key}_s"] = wall
                out[f"{key}_cpu_s"] = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
                out[f"{key}_kernels"] = _kernel_files(cache) - before
                out[f"{key}_backend"] = json.loads(r.stdout)["backend"]
    if "dukf" in names:     # the default run
        for key in ("cold_start", "cold_compile", "warm_start"):
            out[f"{key}_s"], out[f"{key}_cpu_s"] = out[f"dukf_{key}_s"], out[f"dukf_{key}_cpu_s"]
    return out
