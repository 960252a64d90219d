"""numba's process settings and the backend switch, without importing numba: what the applications (a sweep's
workers, its planner) ask of the compiled kernels' runtime, light enough for ``import estimators.apps.sweep``
(``vehicle-estimation report`` needs no numba). numba is imported on the first call that needs it
(:func:`numba_module`); :mod:`estimators.kernels._nb`, the kernels' side, imports it through here."""

from __future__ import annotations

import os

__all__ = ["ENV_SWITCH", "default_backend", "num_threads", "single_thread", "numba_module", "numba_import_error"]

#: environment variable that selects the numpy reference for every built-in estimator when set to ``0``
ENV_SWITCH = "VEHICLE_ESTIMATION_NUMBA"

# numba's OpenMP threads spin at their barriers by default; on a busy machine (more runnable threads than
# cores) that costs more than the parallel region gains. Passive waiting, unless the user chose otherwise.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# GNU OpenMP aborts a process that forks after a parallel region ran ("fork() called from a process already
# using GNU OpenMP, this is unsafe"): reproduce's and the sweeps' process pools, Gymnasium's AsyncVectorEnv
# and any user's multiprocessing fork. A fork-safe threading layer (TBB if installed, else numba's
# workqueue), unless the user chose one.
_USER_LAYER = "NUMBA_THREADING_LAYER" in os.environ
os.environ.setdefault("NUMBA_THREADING_LAYER", "forksafe")

_NUMBA: list = []       # [numba or None, the ImportError or None], once imported


def numba_module():
    """numba (imported on the first call, with the fork-safe threading layer unless the user chose one), or
    ``None`` where it is not installed (the numpy reference stays usable without it)."""
    if not _NUMBA:
        try:  # numba is a dependency, and an optional one for the numpy reference and for plugins
            import numba
        except ImportError as exc:  # pragma: no cover - exercised only without numba
            _NUMBA[:] = [None, exc]
        else:
            if not _USER_LAYER:   # numba may have been imported (and its config read) before this module
                numba.config.THREADING_LAYER = "forksafe"
            _NUMBA[:] = [numba, None]
    return _NUMBA[0]


def numba_import_error() -> ImportError | None:
    """Why numba could not be imported (``None`` when it could)."""
    numba_module()
    return _NUMBA[1]


def default_backend() -> str:
    """``"numba"`` unless numba is missing or ``VEHICLE_ESTIMATION_NUMBA=0`` is set, then ``"numpy"``."""
    flag = os.environ.get(ENV_SWITCH, "1").strip().lower()
    if flag in ("0", "false", "no", "off") or numba_module() is None:
        return "numpy"
    return "numba"


def num_threads() -> int:
    """Threads a parallel kernel may use: numba's setting (``numba.set_num_threads``, else ``NUMBA_NUM_THREADS``),
    read without launching numba's own thread pool."""
    numba = numba_module()
    if numba is None:  # pragma: no cover
        return 1
    from numba.np.ufunc import parallel as _parallel

    if getattr(_parallel, "_is_initialized", False):    # launched (a parallel kernel ran, or set_num_threads)
        return int(numba.get_num_threads())
    return int(numba.config.NUMBA_NUM_THREADS)


def single_thread() -> None:
    """Compiled kernels of this process use one thread (a sweep's pool worker: the pool is the parallelism)."""
    numba = numba_module()
    if numba is not None:
        # numba re-reads the NUMBA_* variables at every compile and refuses a NUMBA_NUM_THREADS other than the one
        # its thread pool was sized with once the pool runs; a forked worker inherits the parent's pool size and
        # the sweep's NUMBA_NUM_THREADS=1 (meant for spawned workers): the environment must agree with the pool,
        # or the worker's first compile (a cold kernel cache) fails. The one thread is set_num_threads' mask.
        os.environ["NUMBA_NUM_THREADS"] = str(numba.config.NUMBA_NUM_THREADS)
        numba.set_num_threads(1)
