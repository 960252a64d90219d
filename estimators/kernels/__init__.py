"""Compiled (numba) kernels of the built-in estimators; the numpy modules are the readable reference.

See :mod:`estimators.kernels.backend` for how an estimator uses them,
:mod:`estimators.kernels.model` for the model kernels, :mod:`estimators.kernels.cache` for where the
compiled kernels are kept and :mod:`estimators.kernels.warm` for compiling them ahead of time.
"""

from ._nb import AVAILABLE, ENV_SWITCH, IMPORT_ERROR, default_backend

__all__ = ["AVAILABLE", "ENV_SWITCH", "IMPORT_ERROR", "default_backend"]
