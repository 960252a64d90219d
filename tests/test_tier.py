"""``run --backend auto`` (the default): with kernels that are not cached the run uses the numpy reference and the
kernels compile in a detached background process for the next run, which uses them; a lock keeps a second run from
compiling the same kernels; the variable that turns the background compile off, and a cache that cannot be written,
start none."""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from estimators.apps.cli import main
from estimators.kernels.cache import BACKGROUND_ENV
from estimators.kernels import AVAILABLE

pytestmark = pytest.mark.skipif(not AVAILABLE, reason="numba not installed")

CACHE_VARS = ("VEHICLE_ESTIMATION_CACHE", "XDG_CACHE_HOME", "NUMBA_CACHE_DIR", "VEHICLE_ESTIMATION_NUMBA")
#: the cheapest estimator to compile (pf-ukf: about 15 s of CPU), on a short drive
RUN = ["run", "--json", "--estimator", "pf-ukf", "--duration", "1"]
LOCK = "compile-state_ukf.lock"


def _env(background: bool, **extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in CACHE_VARS}
    env.update({BACKGROUND_ENV: "1" if background else "0", "PYTHONDONTWRITEBYTECODE": "1"}, **extra)
    return env


def _run(env, *args):
    r = subprocess.run([sys.executable, "-m", "estimators.apps.cli", *RUN, *args], capture_output=True, text=True,
                       env=env, timeout=900)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout), r.stderr.strip().splitlines()


def _kernel_folder(xdg: Path) -> Path:
    (folder,) = (xdg / "vehicle-estimation" / "kernels").iterdir()
    return folder


def _wait_unlocked(lock: Path, timeout: float = 900.0) -> None:
    """Until no process holds ``lock`` (the background compile ended), bounded by a generous timeout."""
    fd = os.open(lock, os.O_RDWR)
    try:
        deadline = time.monotonic() + timeout
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return
            except OSError:
                if time.monotonic() > deadline:
                    raise AssertionError(f"the background compile still holds {lock} after {timeout:.0f} s")
                time.sleep(0.5)
    finally:
        os.close(fd)


def test_the_first_run_is_numpy_while_the_kernels_compile_for_the_next(tmp_path):
    xdg = tmp_path / "xdg"
    env = _env(True, XDG_CACHE_HOME=str(xdg))
    first, err = _run(env)
    assert first["backend"] == "numpy"
    assert "not compiled yet" in first["backend_note"] and "compiling them in the background" in first["backend_note"]
    assert len(err) == 1 and err[0] == f"vehicle-estimation run: {first['backend_note']}"
    folder = _kernel_folder(xdg)
    lock = folder / LOCK
    pid = int(lock.read_text())
    assert pid > 0
    _wait_unlocked(lock)
    log = (folder / "compile-state_ukf.log").read_text()
    assert "4 kernels ready (4 compiled, 0 already cached)" in log, log
    assert len(list(folder.glob("*.nbi"))) >= 4
    second, err = _run(env)
    assert second["backend"] == "numba" and second["backend_note"] is None and err == []
    assert int(lock.read_text()) == pid             # no other compile was started
    for key in ("final", "final_std"):
        for n, v in first[key].items():
            assert second[key][n] == pytest.approx(v, rel=1e-9, abs=0), (key, n)
    assert second["log_likelihood"] == pytest.approx(first["log_likelihood"], rel=1e-9)


def test_a_running_compile_is_not_started_twice(tmp_path):
    """While a compile of the kernels holds the lock, a run uses the numpy reference and starts no second one."""
    xdg = tmp_path / "xdg"
    env = _env(True, XDG_CACHE_HOME=str(xdg))
    # the folder and lock of these sources (the lock file as a background compile holds it)
    r = subprocess.run([sys.executable, "-c", "from estimators.kernels.cache import kernel_cache_dir as k; print(k())"],
                       capture_output=True, text=True, env=env, check=True)
    folder = Path(r.stdout.strip())
    folder.mkdir(parents=True)
    fd = os.open(folder / LOCK, os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        out, err = _run(env)
    finally:
        os.close(fd)
    assert out["backend"] == "numpy" and "compiling in the background" in out["backend_note"]
    assert len(err) == 1
    assert sorted(p.name for p in folder.iterdir()) == [LOCK]       # no log, no kernels: nothing started
    assert (folder / LOCK).read_text() == ""


def test_the_variable_turns_the_background_compile_off(tmp_path):
    xdg = tmp_path / "xdg"
    out, err = _run(_env(False, XDG_CACHE_HOME=str(xdg)))
    assert out["backend"] == "numpy" and f"{BACKGROUND_ENV}=0" in out["backend_note"]
    assert "vehicle-estimation compile --estimator pf-ukf" in out["backend_note"] and len(err) == 1
    assert not (xdg / "vehicle-estimation").exists()       # nothing written: no lock, no log, no kernels


def test_a_cache_that_cannot_be_written_compiles_nothing_and_says_so_once(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    out, err = _run(_env(True, VEHICLE_ESTIMATION_CACHE=str(blocker / "cache")))
    assert out["backend"] == "numpy" and "cannot be written" in out["backend_note"]
    assert len(err) == 1 and "KernelCacheWarning" in err[0] and "cannot be written" in err[0], err
    assert "nothing compiles in the background" in err[0] and "VEHICLE_ESTIMATION_CACHE" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]


def test_backend_numpy_and_numba_are_what_they_say(capsys):
    """``--backend numpy`` runs the reference without a note; ``--backend numba`` the kernels (compiled in this
    process if needed); an unknown value is refused."""
    assert main(["run", "--json", "--estimator", "dukf", "--duration", "0.5", "--backend", "numpy"]) == 0
    ref = json.loads(capsys.readouterr().out)
    assert ref["backend"] == "numpy" and ref["backend_note"] is None
    assert main(["run", "--json", "--estimator", "dukf", "--duration", "0.5", "--backend", "numba"]) == 0
    fast = json.loads(capsys.readouterr().out)
    assert fast["backend"] == "numba" and fast["backend_note"] is None
    for n, v in ref["final"].items():
        assert fast["final"][n] == pytest.approx(v, rel=1e-9)
    assert main(["run", "--backend", "fast"]) == 2
    assert "invalid choice: 'fast'" in capsys.readouterr().err
