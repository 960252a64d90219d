"""The README's set-up, as a new user runs it: a wheel of the checkout installed into a fresh environment, a compiled
estimate from a folder outside the repository, then the README's second command (``pip install -e``) over the same
environment and the estimate again; and an install whose site-packages is read-only.

Nothing is downloaded: the fresh environments see the test environment's packages (its site-packages appended to
their ``sys.path``, as ``--system-site-packages`` would), the packages are installed with ``--no-deps
--no-build-isolation --no-index``. Each run uses a temporary ``XDG_CACHE_HOME``. The estimate is a 2 s drive of the
default estimator (``dukf``): the compiled path (its kernel is compiled and cached in the first run, read in the
others; ``NUMBA_DEBUG_CACHE`` shows which), not the whole default 60 s."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from estimators.kernels import AVAILABLE

ROOT = Path(__file__).resolve().parents[1]
KERNEL = "kernel.dukf_rows"

pytestmark = [pytest.mark.slow, pytest.mark.skipif(not AVAILABLE, reason="numba not installed")]


def _setuptools_ok() -> bool:
    try:
        return int(version("setuptools").split(".")[0]) >= 77
    except Exception:       # noqa: BLE001 (not installed, or a version string we cannot read)
        return False


needs_build = pytest.mark.skipif(not _setuptools_ok(), reason="building the wheel without network needs "
                                 "setuptools>=77 in the test environment (pip install -e \".[test]\")")


#: variables of the test's own environment that would point the fresh installs elsewhere
FOREIGN = ("VEHICLE_ESTIMATION_CACHE", "NUMBA_CACHE_DIR", "VEHICLE_ESTIMATION_NUMBA", "PYTHONPATH", "PYTHONHOME")


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in FOREIGN}
    env.update(PYTHONDONTWRITEBYTECODE="1", **extra)
    return env


def _run(cmd, **kw) -> subprocess.CompletedProcess:
    kw.setdefault("env", _env())
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=900, **kw)
    assert r.returncode == 0, f"{cmd} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A copy of the checkout (sources only), a wheel built from it and a cache folder shared by the module's runs."""
    base = tmp_path_factory.mktemp("install")
    src = base / "checkout"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", "__pycache__", "*.egg-info", "build", "dist",
                                                            ".pytest_cache", "out", "results"))
    if _setuptools_ok():
        _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q",
              "-w", base / "dist", src])
    wheels = list((base / "dist").glob("vehicle_estimation-*.whl")) if (base / "dist").exists() else []
    elsewhere = base / "elsewhere"
    elsewhere.mkdir()
    return {"base": base, "src": src, "wheel": wheels[0] if wheels else None, "xdg": base / "xdg",
            "elsewhere": elsewhere}


def _fresh_env(path: Path) -> tuple[Path, Path]:
    """A new virtual environment that sees the test environment's packages; returns (python, site-packages)."""
    _run([sys.executable, "-m", "venv", "--without-pip", path])
    py = path / "bin" / "python"
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    ours = [p for p in sys.path if p.endswith(("site-packages", "dist-packages")) and os.path.isdir(p)]
    (site / "_test_environment.pth").write_text("\n".join(ours) + "\n")
    return py, site


def _pip(py: Path, *args) -> None:
    _run([py, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index", *args])


def _snapshot(site: Path) -> dict:
    return {str(p.relative_to(site)): (p.stat().st_size, p.stat().st_mtime_ns) for p in site.rglob("*")}


def _estimate(venv: Path, work: dict, prefix=()) -> tuple[dict, str, str]:
    """``vehicle-estimation run`` (compiled dukf: ``--backend numba``, the kernels compile in the run when not
    cached; 2 s drive) from a folder outside the repository; returns (the JSON object, numba's cache log lines,
    stderr)."""
    env = _env(XDG_CACHE_HOME=str(work["xdg"]), NUMBA_DEBUG_CACHE="1", MPLBACKEND="Agg")
    r = _run([*prefix, venv / "bin" / "vehicle-estimation", "run", "--estimator", "dukf", "--duration", "2",
              "--backend", "numba", "--json"], cwd=work["elsewhere"], env=env)
    lines = r.stdout.strip().splitlines()
    log = "\n".join(ln for ln in lines if ln.startswith("[cache]"))
    return json.loads(lines[-1]), log, r.stderr


def _check(out: dict) -> None:
    assert out["estimator"] == "dukf" and out["model"] == "four-wheel" and out["steps"] == 200
    for name, true in out["true"].items():
        assert math.isfinite(out["final"][name]) and abs(out["final"][name] / true - 1.0) < 0.2, (name, out)
    assert not out["diverged"]


def _imported_from(py: Path, work: dict) -> Path:
    r = _run([py, "-c", "import estimators; print(estimators.__file__)"], cwd=work["elsewhere"])
    return Path(r.stdout.strip()).parent


@needs_build
def test_the_readme_sequence_leaves_a_working_command(work):
    """``pip install .`` (here: the wheel), a compiled estimate from elsewhere, then ``pip install -e .`` over the same
    environment and the estimate again: both work, the kernels live in the cache folder, nothing is written into
    site-packages, and the editable install leaves nothing of the first one behind (a leftover
    ``site-packages/estimators`` folder would shadow it as a namespace package)."""
    py, site = _fresh_env(work["base"] / "venv")
    _pip(py, work["wheel"])
    assert _imported_from(py, work) == site / "estimators"
    before = _snapshot(site)
    out, log, err = _estimate(py.parent.parent, work)
    _check(out)
    kernels = work["xdg"] / "vehicle-estimation" / "kernels"
    assert f"data saved to '{kernels}" in log and KERNEL in log      # compiled, and cached in the cache folder
    assert "KernelCacheWarning" not in err and "Traceback" not in err
    assert _snapshot(site) == before, "the run wrote into site-packages"
    # the README's second command
    _pip(py, "-e", work["src"])
    assert not (site / "estimators").exists() and not (site / "vehicle_env").exists()
    assert _imported_from(py, work) == work["src"] / "estimators"
    after_editable = _snapshot(site)
    out2, log2, err2 = _estimate(py.parent.parent, work)
    _check(out2)
    assert f"data loaded from '{kernels}" in log2 and KERNEL in log2     # the same sources: the same kernels
    assert "data saved" not in log2 and "Traceback" not in err2
    assert out2["final"] == out["final"]
    assert _snapshot(site) == after_editable


@needs_build
def test_a_read_only_install_estimates(work):
    """An install whose site-packages cannot be written (a system Python, an image run as another user): the compiled
    estimate works and its kernels go to the cache folder; at most one line about the cache."""
    from test_kernel_cache import _read_only

    py, site = _fresh_env(work["base"] / "venv-ro")
    _pip(py, work["wheel"])
    prefix = _read_only(site)
    probe = subprocess.run([*prefix, sys.executable, "-c", f"open({str(site / 'probe')!r}, 'w')"],
                           capture_output=True, text=True, env=_env())
    assert probe.returncode != 0 and "Permission" in probe.stderr         # it really is read-only
    before = _snapshot(site)
    out, log, err = _estimate(py.parent.parent, work, prefix)
    _check(out)
    assert KERNEL in log and f"{work['xdg']}" in log                       # the compiled kernel, from the cache folder
    assert err.count("KernelCacheWarning") <= 1 and "Traceback" not in err
    assert _snapshot(site) == before
