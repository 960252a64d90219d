"""The compiled kernels' disk cache: in the user's cache folder, never in the installed package.

Where: ``<root>/kernels/<version>-<key>/`` with ``<root>`` the project's cache folder
(:func:`vehicle_env.cache.cache_root`: ``$VEHICLE_ESTIMATION_CACHE``, else
``$XDG_CACHE_HOME/vehicle-estimation``, else ``~/.cache/vehicle-estimation``); when only numba's own
``NUMBA_CACHE_DIR`` is set (in the environment, or ``numba.config.CACHE_DIR`` before the kernels are
defined), ``<root>`` is ``$NUMBA_CACHE_DIR/vehicle-estimation``. ``<version>`` is the installed
package's version and ``<key>`` a hash of every source file that kernels are compiled from
(:data:`KERNEL_SOURCES`), of numba's version and of the Python implementation: numba keys a cached
function on its own file only, so after an edit of, say, ``elementary.py`` a kernel cached from the
old sources would still run the old ``atan2`` (or, when a work-array size changed, write past its
arrays). With the key in the folder name, changed sources never meet old kernels. A wheel and an
editable install of the same sources share the folder. Old folders are not removed (delete the
``kernels`` folder at any time).

How: a numba cache locator of this package (:class:`_KernelLocator`), given to each kernel by
:func:`enable` (``njit`` of :mod:`estimators.kernels._nb`), so that it works whatever numba read from
its configuration before this package was imported, and numba's other caches (the user's own
``cache=True`` functions) are untouched.

A folder that cannot be written (a read-only home, a container run as another user): the kernels
compile in every process, and the first failed write says so once, in one line on stderr (a
:class:`KernelCacheWarning`), never a traceback; kernels already cached there (``vehicle-estimation
compile`` run when the image was built) are still read. An unreadable folder is the same as an empty one.
"""

from __future__ import annotations

import hashlib
import os
import platform
import sys
import warnings
from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from vehicle_env.cache import CACHE_ENV, cache_root


__all__ = ["KERNEL_SOURCES", "KernelCacheWarning", "kernel_cache_dir", "source_key", "enable", "cache_state",
           "kernels_ready", "open_in_cache", "BACKGROUND_ENV"]

#: environment variable that turns off, when ``0`` (``false``, ``no``, ``off``), the background compile that
#: ``vehicle-estimation run`` / ``estimate --backend auto`` start for kernels not in the cache
#: (:mod:`estimators.apps.cli.tier`)
BACKGROUND_ENV = "VEHICLE_ESTIMATION_BACKGROUND_COMPILE"

#: the source files kernels are compiled from, as globs relative to the folder holding the ``estimators``
#: package (a kernel may only use code and constants from these files)
KERNEL_SOURCES = ("estimators/kernels/*.py", "estimators/filters/*/kernel*.py")

_PROJECT = Path(__file__).resolve().parents[2]      # the folder holding the estimators package
_STATE: dict = {"dir": None, "read_only": False, "warned": False, "error": None}


class KernelCacheWarning(UserWarning):
    """The compiled kernels' disk cache cannot be written: they compile again in every process (said once)."""


def source_key(files=None) -> str:
    """Hash (16 hex digits) of the kernels' source files (default: those of :data:`KERNEL_SOURCES`, by name and
    content), numba's version and the Python implementation."""
    import numba

    if files is None:
        files = sorted({p for pattern in KERNEL_SOURCES for p in _PROJECT.glob(pattern)})
    h = hashlib.sha256()
    for f in files:
        f = Path(f)
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    h.update(f"numba {numba.__version__} {sys.implementation.cache_tag} {platform.machine()}".encode())
    return h.hexdigest()[:16]


def _version() -> str:
    try:
        return version("vehicle-estimation")
    except PackageNotFoundError:      # a source tree on sys.path, not installed
        return "0+unknown"


def kernel_cache_dir() -> Path:
    """The kernel cache folder of these sources (see the module docstring); nothing is created."""
    if not os.environ.get(CACHE_ENV) and _numba_cache_dir():
        root = Path(_numba_cache_dir()).expanduser().absolute() / "vehicle-estimation"
    else:
        root = cache_root()
    return root / "kernels" / f"{_version()}-{source_key()}"


def _numba_cache_dir() -> str:
    import numba

    return os.environ.get("NUMBA_CACHE_DIR") or getattr(numba.config, "CACHE_DIR", "") or ""


def cache_state() -> dict:
    """``{"dir": the folder this process uses (None before the first kernel), "read_only": True once a write
    failed, "error": that error}`` (for ``vehicle-estimation compile`` and the tests)."""
    return {k: _STATE[k] for k in ("dir", "read_only", "error")}


def _folder() -> str:
    if _STATE["dir"] is None:
        _STATE["dir"] = str(kernel_cache_dir())
    return _STATE["dir"]


def _cannot_write(exc: OSError, consequence: str = "compiled kernels are not cached and compile again in every "
                                                  "process") -> None:
    _STATE["read_only"] = True
    _STATE["error"] = exc
    if _STATE["warned"]:
        return
    _STATE["warned"] = True
    reason = exc.strerror or type(exc).__name__
    # warn_explicit with no source file: one line on stderr ("vehicle-estimation:0: KernelCacheWarning: ...")
    warnings.warn_explicit(
        f"the kernel cache {_STATE['dir']} cannot be written ({reason}): {consequence}; set "
        f"VEHICLE_ESTIMATION_CACHE to a writable folder", KernelCacheWarning, "vehicle-estimation", 0)


def open_in_cache(name: str, consequence: str):
    """``os.open`` of the file ``name`` (created if missing) in this process's kernel cache folder (made if
    missing), read-write: a lock or log file of a background compile. A folder that cannot be written gives
    ``None`` and the one-line :class:`KernelCacheWarning` (once per process), ending with ``consequence``."""
    folder = Path(_folder())
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return os.open(folder / name, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        _cannot_write(exc, consequence)
        return None


def kernels_ready(kernels) -> bool:
    """Whether every kernel of ``kernels`` (``"module:function"``) is compiled in this process or read from the
    kernel cache without a compile: numba's own lookup (its index file in the cache folder, the source file's
    stamp, this machine's CPU and the function's bytecode) without loading the code. Imports the kernels'
    modules (and numba); a numba whose cache internals differ from those known here answers True (the kernels
    then compile in-process on first use, as without this check)."""
    for kernel in kernels:
        module, _, name = kernel.partition(":")
        disp = getattr(import_module(module), name)
        if disp.overloads:
            continue
        try:
            cache = disp._cache
            index = cache._cache_file._load_index()
            from numba.core.registry import cpu_target

            codegen = cpu_target.target_context.codegen()
            if not any(key == cache._index_key(key[0], codegen) for key in index):
                return False
        except (OSError, EOFError, ValueError, TypeError, ImportError):     # unreadable or foreign: as if empty
            return False
        except AttributeError:      # pragma: no cover - another numba's internals
            return True
    return True


def enable(dispatcher) -> None:
    """Cache the compiled overloads of the numba ``dispatcher`` (made with ``cache=False``) in the kernel cache
    folder."""
    dispatcher._cache = _kernel_cache_class()(dispatcher.py_func)


_CLASS: list = []


def _kernel_cache_class():
    """numba's function cache with this package's locator (the classes are made on first use: numba is optional
    for the numpy reference)."""
    if _CLASS:
        return _CLASS[0]
    from numba.core.caching import (CompileResultCacheImpl, FunctionCache, _CacheLocator,
                                    _SourceFileBackedLocatorMixin)

    class _KernelLocator(_SourceFileBackedLocatorMixin, _CacheLocator):
        """Every kernel of this package in the one folder :func:`kernel_cache_dir` (numba's source stamp, the
        hash of the kernel's own file, still checked: a bonus)."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = _folder()

        def get_cache_path(self):
            return self._cache_path

        @classmethod
        def from_function(cls, py_func, py_file):
            return cls(py_func, py_file)     # the folder is made (and its writability tried) at the first save

    class _KernelCacheImpl(CompileResultCacheImpl):
        _locator_classes = [_KernelLocator]

    class KernelCache(FunctionCache):
        """numba's ``FunctionCache`` in the kernel cache folder; an unusable folder costs a compile, never an
        error."""

        _impl_class = _KernelCacheImpl

        def load_overload(self, sig, target_context):
            try:
                return super().load_overload(sig, target_context)
            except OSError:         # unreadable: as if empty (the kernel compiles)
                return None

        def save_overload(self, sig, data):
            if _STATE["read_only"]:
                return
            try:
                super().save_overload(sig, data)
            except OSError as exc:
                _cannot_write(exc)

    _CLASS.append(KernelCache)
    return KernelCache
