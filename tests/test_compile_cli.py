"""``vehicle-estimation compile``: the kernels compile into the kernel cache ahead of time, one line per kernel, and
a later run reads exactly those kernels (same argument types) instead of compiling."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from estimators.apps.cli import main
from estimators.kernels import AVAILABLE

pytestmark = pytest.mark.skipif(not AVAILABLE, reason="numba not installed")

PF_KERNELS = ["state_ukf", "particles_predict", "particles_update", "particles_move"]

#: a pf-ukf run on a recorded drive (the `run` path: est.step per step), reporting every kernel's compiles and reads
RUN_PF = """
import json
import estimators
from estimators.analysis import runs
from numba.core.registry import CPUDispatcher
import estimators.filters.pf_ukf.kernel as pf
sim = runs.simulate("four-wheel", "sine-steer", seeds=2, duration=1.0)
tr = runs.estimate(sim, "pf-ukf", num_particles=64)
stats = {k: [sum(getattr(pf, k).stats.cache_hits.values()), sum(getattr(pf, k).stats.cache_misses.values())]
         for k in {kernels}}
print(json.dumps(stats))
"""


def _cli(args, cache, **env):
    e = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    e.update(VEHICLE_ESTIMATION_CACHE=str(cache), **env)
    return subprocess.run([sys.executable, "-m", "estimators.apps.cli", *args], capture_output=True, text=True, env=e,
                          timeout=900)


def test_compile_warms_what_a_run_uses(tmp_path):
    cache = tmp_path / "cache"
    r = _cli(["compile", "--estimator", "pf-ukf"], cache)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith("kernel cache: ") and str(cache / "kernels") in lines[0]
    assert [ln.split()[0] for ln in lines[1:-1]] == PF_KERNELS
    for ln in lines[1:-1]:
        m = re.search(r"compiled in (\d+\.\d) s \(CPU (\d+\.\d) s\)", ln)
        assert m and float(m.group(2)) > 0, ln
    assert lines[-1].startswith("4 kernels ready (4 compiled, 0 already cached)")
    again = _cli(["compile", "--estimator", "pf-ukf"], cache)
    assert again.returncode == 0 and [ln.split("  ")[-1] for ln in again.stdout.splitlines()[1:-1]] == \
        ["in the cache"] * 4
    run = subprocess.run([sys.executable, "-c", RUN_PF.replace("{kernels}", repr(PF_KERNELS))], capture_output=True,
                         text=True, timeout=900, env={**os.environ, "VEHICLE_ESTIMATION_CACHE": str(cache)})
    assert run.returncode == 0, run.stderr
    stats = __import__("json").loads(run.stdout.strip().splitlines()[-1])
    assert all(hits >= 1 and misses == 0 for hits, misses in stats.values()), stats      # read, never compiled


def test_compile_refuses_bad_names_and_an_unwritable_cache(tmp_path, capsys):
    assert main(["compile", "--estimator", "dukf", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'nope'" in err[0] and "dukf" in err[0]
    blocker = tmp_path / "file"
    blocker.write_text("")
    r = _cli(["compile", "--estimator", "pf-ukf"], blocker / "cache")
    assert r.returncode == 1 and "cannot be written" in r.stderr and "Traceback" not in r.stderr


def test_compile_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["compile", "--help"])
    assert exc.value.code == 0 and "--estimator" in capsys.readouterr().out


HEAVY = ("numba", "pandas", "matplotlib", "scipy", "highway_env", "pyarrow", "ray", "estimators.core.base")

HELP = """
import sys
from estimators.apps.cli import main
try:
    main({argv!r})
except SystemExit as exc:
    assert exc.code == 0, exc.code
print("LOADED:" + " ".join(m for m in {heavy!r} if m in sys.modules))
"""


@pytest.mark.parametrize("argv", [["--help"], ["compile", "--help"], ["run", "--help"], []])
def test_help_imports_no_heavy_library(argv):
    """``vehicle-estimation --help`` (and a subcommand's) stays fast: the subcommands import their libraries when they
    run, and ``import estimators`` imports the filters on first use, so no numba, pandas, matplotlib or scipy."""
    r = subprocess.run([sys.executable, "-c", HELP.format(argv=argv, heavy=HEAVY)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[-1] == "LOADED:", r.stdout.splitlines()[-1]
