"""The compiled kernels' disk cache: in the user's cache folder (never next to the sources), keyed on the package
version and the kernels' sources, and harmless when it cannot be written."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from estimators.kernels import AVAILABLE

pytestmark = pytest.mark.skipif(not AVAILABLE, reason="numba not installed")

ROOT = Path(__file__).resolve().parents[1]
CACHE_VARS = ("VEHICLE_ESTIMATION_CACHE", "XDG_CACHE_HOME", "NUMBA_CACHE_DIR")


@pytest.fixture
def clean_env(monkeypatch):
    import numba

    for var in CACHE_VARS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    return monkeypatch


def test_the_cache_folder_follows_the_environment(clean_env, tmp_path):
    """``$VEHICLE_ESTIMATION_CACHE``, else ``$NUMBA_CACHE_DIR/vehicle-estimation``, else an absolute
    ``$XDG_CACHE_HOME/vehicle-estimation``, else ``~/.cache/vehicle-estimation``; kernels in ``kernels/<version>-<key>``,
    the highway-env recordings in ``highway/`` of the same root."""
    from vehicle_env.profiles.highway import cache_dir

    from estimators.kernels.cache import kernel_cache_dir, source_key

    key = source_key()
    assert len(key) == 16
    leaf = kernel_cache_dir().name
    assert leaf.endswith("-" + key) and leaf.split("-")[0][0].isdigit()       # <version>-<key>
    home = Path.home() / ".cache" / "vehicle-estimation"
    assert kernel_cache_dir().parent == home / "kernels" and cache_dir() == home / "highway"
    clean_env.setenv("XDG_CACHE_HOME", "relative/path")                   # not absolute: ignored (XDG spec)
    assert kernel_cache_dir().parent == home / "kernels"
    clean_env.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert kernel_cache_dir().parent == tmp_path / "xdg" / "vehicle-estimation" / "kernels"
    assert cache_dir() == tmp_path / "xdg" / "vehicle-estimation" / "highway"
    clean_env.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    assert kernel_cache_dir().parent == tmp_path / "numba" / "vehicle-estimation" / "kernels"
    assert cache_dir() == tmp_path / "xdg" / "vehicle-estimation" / "highway"    # numba's variable: kernels only
    clean_env.setenv("VEHICLE_ESTIMATION_CACHE", str(tmp_path / "ours"))
    assert kernel_cache_dir() == tmp_path / "ours" / "kernels" / leaf
    assert cache_dir() == tmp_path / "ours" / "highway"


def test_the_key_changes_with_any_kernel_source(tmp_path):
    """numba keys a cached kernel on its own file only; the folder key covers every file kernels are compiled from,
    so an edit of a callee's file (here ``b.py``) gives a new folder, an unchanged tree the same one."""
    from estimators.kernels.cache import source_key

    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("x = 1\n")
    b.write_text("y = 2\n")
    k0 = source_key([a, b])
    assert source_key([a, b]) == k0
    b.write_text("y = 3\n")
    assert source_key([a, b]) != k0
    b.write_text("y = 2\n")
    assert source_key([a, b]) == k0
    assert source_key([a]) != k0


def test_kernels_compile_only_from_the_hashed_sources():
    """Every module that defines kernels is covered by ``KERNEL_SOURCES``, and imports nothing but numpy, math and
    modules of its own package (a kernel freezes the code and constants it uses: from elsewhere they would escape
    the key)."""
    from estimators.kernels.cache import KERNEL_SOURCES

    hashed = {p.resolve() for pattern in KERNEL_SOURCES for p in ROOT.glob(pattern)}
    kernel_modules = [p for p in (ROOT / "estimators").glob("**/*.py") if "@njit" in p.read_text()]
    assert len(kernel_modules) >= 6
    for path in kernel_modules:
        assert path.resolve() in hashed, path
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 0:
                assert node.module in ("__future__", "numpy", "math"), (path.name, node.module)
            elif isinstance(node, ast.Import):
                assert all(n.name in ("numpy", "math") for n in node.names), (path.name, [n.name for n in node.names])


TINY = '''
from estimators.kernels._nb import njit


@njit
def inner(x):
    return 2.0 * x


@njit(entry=True)
def outer(x):
    return inner(x) + 1.0


@njit(entry=True)
def other(x):
    return inner(x) - 1.0
'''

RUN_TINY = '''
import tinykernels as t
from estimators.kernels.cache import cache_state
assert t.outer(1.5) == 4.0 and t.other(1.5) == 2.0
hits = sum(sum(d.stats.cache_hits.values()) for d in (t.outer, t.other))
print(cache_state()["dir"], hits)
'''


def _run_tiny(folder: Path, env: dict):
    r = subprocess.run([sys.executable, "-c", RUN_TINY], cwd=folder, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    where, hits = r.stdout.split()
    return Path(where), int(hits), r.stderr


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in CACHE_VARS and k != "NUMBA_DEBUG_CACHE"}
    env.update(PYTHONDONTWRITEBYTECODE="1", **extra)
    return env


def test_kernels_are_cached_in_the_cache_folder_and_read_back(tmp_path):
    """A kernel compiles into ``$XDG_CACHE_HOME/vehicle-estimation/kernels/<version>-<key>/`` (nothing is written next
    to its source), and the next process reads it from there instead of compiling."""
    src = tmp_path / "src"
    src.mkdir()
    (src / "tinykernels.py").write_text(TINY)
    env = _env(XDG_CACHE_HOME=str(tmp_path / "xdg"))
    where, hits, err = _run_tiny(src, env)
    assert where.parent == tmp_path / "xdg" / "vehicle-estimation" / "kernels"
    assert hits == 0 and "KernelCacheWarning" not in err
    assert sorted(p.name.split("-")[0] for p in where.glob("*.nbi")) == ["tinykernels.inner", "tinykernels.other",
                                                                          "tinykernels.outer"]
    assert sorted(p.name for p in src.rglob("*")) == ["tinykernels.py"]
    again, hits, _ = _run_tiny(src, env)
    assert again == where and hits == 2


def _read_only(path: Path) -> list[str]:
    """Make ``path`` (a tree) read-only for the subprocess: the command prefix that drops root's right to ignore file
    modes (``setpriv``), or ``[]`` for another user."""
    for p in [path, *path.rglob("*")]:
        p.chmod(p.stat().st_mode & ~0o222)
    if os.geteuid() != 0:
        return []
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("running as root without setpriv: a read-only folder cannot be made read-only for this process")
    return [setpriv, "--inh-caps=-all", "--bounding-set=-dac_override,-dac_read_search,-fowner", "--"]


def test_an_unwritable_cache_costs_a_compile_and_one_line(tmp_path):
    """A cache folder that cannot be made: the kernels compile and work, and one line on stderr says so (a
    ``KernelCacheWarning``, not a traceback), however many kernels compile. A read-only folder that already holds the
    kernels (a cache warmed when an image was built) is read, silently."""
    src = tmp_path / "src"
    src.mkdir()
    (src / "tinykernels.py").write_text(TINY)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    _, hits, err = _run_tiny(src, _env(VEHICLE_ESTIMATION_CACHE=str(blocker / "cache")))
    lines = err.strip().splitlines()
    assert hits == 0 and len(lines) == 1 and "KernelCacheWarning" in lines[0] and "cannot be written" in lines[0]
    assert "VEHICLE_ESTIMATION_CACHE" in lines[0] and "Traceback" not in err
    # a warmed cache, then made read-only
    warm = tmp_path / "warm"
    where, hits, err = _run_tiny(src, _env(VEHICLE_ESTIMATION_CACHE=str(warm)))
    assert hits == 0 and err == ""
    prefix = _read_only(warm)
    r = subprocess.run(prefix + [sys.executable, "-c", RUN_TINY], cwd=src, capture_output=True, text=True,
                       env=_env(VEHICLE_ESTIMATION_CACHE=str(warm)), timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(where), "2"] and r.stderr == ""
    # read-only and empty: compiles, one line
    empty = tmp_path / "empty"
    empty.mkdir()
    prefix = _read_only(empty)
    r = subprocess.run(prefix + [sys.executable, "-c", RUN_TINY], cwd=src, capture_output=True, text=True,
                       env=_env(VEHICLE_ESTIMATION_CACHE=str(empty)), timeout=600)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "KernelCacheWarning" in lines[0] and "Permission denied" in lines[0]
