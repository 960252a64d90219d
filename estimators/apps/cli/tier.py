"""``--backend auto`` of ``run`` and ``estimate``: the first run after an install does not wait for a compile.

``auto`` (the default) runs the compiled kernels when every kernel the estimator uses is ready (compiled in this
process or in the kernel cache: :func:`estimators.kernels.cache.kernels_ready`, a look at the cache folder's
index files). Otherwise this run uses the numpy reference (the same numbers, to 1e-9; faster than a compile of
the kernels on one run) and says so in one line on stderr and in the JSON's ``backend_note``, while
``vehicle-estimation compile --estimator NAME`` compiles the kernels for the next run in a detached background
process (its own session, niced by 10, its output in ``compile-<kernel>.log`` of the kernel cache folder). A
lock file beside the log (``compile-<kernel>.lock``, held by the background process for as long as it runs)
keeps two runs from compiling the same kernels twice. Nothing compiles when the cache folder cannot be written
(one line says so), nor when :data:`BACKGROUND_ENV` is ``0``.

``numba`` compiles in-process when needed (the library's default, ``backend=None``), ``numpy`` runs the reference.
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from estimators.core.registry import get
from estimators.kernels import AVAILABLE, IMPORT_ERROR, default_backend
from estimators.kernels.cache import BACKGROUND_ENV, cache_state, kernels_ready, open_in_cache

from .common import UsageError

try:
    import fcntl
except ImportError:      # pragma: no cover - not POSIX: no background compile
    fcntl = None

__all__ = ["BACKENDS", "BACKGROUND_ENV", "Tier", "check_backend", "choose_backend", "start_compile"]

#: the values of ``--backend``
BACKENDS = ("auto", "numba", "numpy")


@dataclass(frozen=True)
class Tier:
    """The backend a run asks its estimator for (``None``: the library's default) and, when that is not what
    ``--backend`` could have meant, the one line saying why (``note``)."""

    backend: str | None
    note: str | None = None
    compile_pid: int | None = None      #: the background compile this run started
    said: bool = False      #: the note was said on stderr already (the kernel cache's one line: cannot be written)

    def runs_on(self, estimator: str) -> str:
        """The backend a classic-layout run of ``estimator`` uses with this tier."""
        if self.backend is not None:
            return self.backend
        return default_backend() if getattr(get(estimator), "compiled_kernels", ()) else "numpy"


def background_enabled() -> bool:
    return os.environ.get(BACKGROUND_ENV, "1").strip().lower() not in ("0", "false", "no", "off")


def check_backend(estimator: str, backend: str) -> None:
    """``--backend`` of a run of ``estimator``: :class:`UsageError` for an unknown value, ``numba`` without numba
    or for an estimator without kernels (a numpy-only plugin)."""
    if backend not in BACKENDS:
        raise UsageError(f"--backend: unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    if backend == "numba":
        if not AVAILABLE:
            raise UsageError(f"--backend numba: numba is not installed ({IMPORT_ERROR}); use --backend numpy")
        if not getattr(get(estimator), "compiled_kernels", ()):
            raise UsageError(f"--backend numba: the {estimator!r} estimator has no compiled kernels (numpy only)")


def choose_backend(estimator: str, backend: str = "auto", compiled: bool = True) -> Tier:
    """The tier of one run of ``estimator`` (a registered name) with ``--backend backend``; ``compiled=False``
    where the run's model has no kernels (a full-layout model: the estimator says so itself). ``auto`` with kernels
    that are not ready starts their background compile (:func:`start_compile`)."""
    if backend != "auto":
        return Tier(backend)
    kernels = getattr(get(estimator), "compiled_kernels", ())
    if not (compiled and kernels and AVAILABLE and default_backend() == "numba"):
        return Tier(None)
    if kernels_ready(kernels):
        return Tier("numba")
    warned = cache_state()["read_only"]
    why, pid = start_compile(estimator, kernels)
    return Tier("numpy", f"backend: numpy reference for this run (the {estimator} kernels are not compiled yet); "
                         f"{why}", pid, said=cache_state()["read_only"] and not warned)


def _lock_name(kernels) -> str:
    """``compile-<the filter's kernel>``: the first kernel names an estimator's set (the -paper variants share it)."""
    return "compile-" + kernels[0].rpartition(":")[2]


def start_compile(estimator: str, kernels) -> tuple[str, int | None]:
    """Start ``vehicle-estimation compile --estimator estimator`` in a detached background process, unless
    :data:`BACKGROUND_ENV` turns it off, the cache folder cannot be written or a compile of these kernels is
    running (its lock file is held). Returns the clause saying what happened and the process id (or None)."""
    by_hand = f"`vehicle-estimation compile --estimator {estimator}` compiles them"
    if not background_enabled():
        return f"no background compile ({BACKGROUND_ENV}=0); {by_hand}", None
    if fcntl is None:       # pragma: no cover - not POSIX
        return f"no background compile on this platform; {by_hand}", None
    base = _lock_name(kernels)
    fd = open_in_cache(base + ".lock", "this run uses the numpy reference and nothing compiles in the background")
    if fd is None:
        return f"the kernel cache cannot be written ({cache_state()['error']}): nothing compiles", None
    folder = Path(cache_state()["dir"])
    log = folder / (base + ".log")
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:     # held: a background compile of these kernels is running
            return f"they are compiling in the background (log: {log})", None
        env = {**os.environ, "VEHICLE_ESTIMATION_CACHE": str(folder.parents[1]), BACKGROUND_ENV: "0"}
        env.pop("NUMBA_CACHE_DIR", None)     # the folder is named by VEHICLE_ESTIMATION_CACHE
        code = ("import os, sys\n"
                "os.nice(10) if hasattr(os, 'nice') else None\n"
                "from estimators.apps.cli import main\n"
                f"sys.exit(main(['compile', '--estimator', {estimator!r}]))\n")
        try:
            with open(log, "w") as out:
                # in the cache folder (no package there to shadow this one), with this package importable
                proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL, stdout=out,
                                        stderr=subprocess.STDOUT, env=_with_package(env), start_new_session=True,
                                        pass_fds=(fd,), cwd=str(folder))
        except OSError as exc:
            return f"the background compile could not start ({exc}); {by_hand}", None
        # the child holds the lock (an inherited descriptor of the locked file) for as long as it runs
        os.ftruncate(fd, 0)
        os.write(fd, f"{proc.pid}\n".encode())
        _STARTED.append(proc)
        return f"compiling them in the background for the next run (log: {log})", proc.pid
    finally:
        os.close(fd)


def _with_package(env: dict) -> dict:
    """``env`` with the folder holding this ``estimators`` package first on ``PYTHONPATH`` unless this process has it
    on ``sys.path`` other than through its working folder (a source tree run from its root)."""
    project = Path(__file__).resolve().parents[3]
    if project in {Path(p).resolve() for p in sys.path if p}:
        return env
    return {**env, "PYTHONPATH": os.pathsep.join(filter(None, (str(project), env.get("PYTHONPATH"))))}


#: the background compiles this process started (kept so that none is reaped, or warned about, while it runs)
_STARTED: list = []
