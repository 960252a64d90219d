"""Compiled (numba) kernels of the built-in estimators; the numpy modules are the readable reference.

See :mod:`estimators.kernels.backend` for how an estimator uses them,
:mod:`estimators.kernels.model` for the model kernels, :mod:`estimators.kernels.cache` for where the
compiled kernels are kept and :mod:`estimators.kernels.warm` for compiling them ahead of time.

The names below are :mod:`estimators.kernels._nb`'s, loaded (with numba) on first use: importing a light module of
this package (:mod:`estimators.kernels.runtime`, :mod:`estimators.kernels.layout`) does not import numba.
"""

from importlib import import_module as _import_module

__all__ = ["AVAILABLE", "ENV_SWITCH", "IMPORT_ERROR", "default_backend"]


def __getattr__(name: str):
    if name in __all__:
        return getattr(_import_module("._nb", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
