"""Compiled (numba) kernels of the built-in estimators; the numpy modules are the readable reference.

See :mod:`estimators.compiled.backend` for how an estimator uses them and
:mod:`estimators.compiled.model` for the model kernels.
"""

from ._nb import AVAILABLE, ENV_SWITCH, default_backend

__all__ = ["AVAILABLE", "ENV_SWITCH", "default_backend"]
