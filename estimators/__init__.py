"""estimators: batched dual/joint Kalman and particle filters for vehicle state and parameter estimation.

>>> import estimators
>>> est = estimators.make("dukf", model="four-wheel", batch_size=4)
>>> estimate = est.reset(theta0={"m": 1500, "Cx": 1.8e5, "Cy": 4e4})

The names below are imported on first use (so that ``vehicle-estimation --help`` or a command that needs
none of them does not import numpy's and scipy's machinery); ``import estimators`` registers the RL task ids
with Gymnasium (:mod:`estimators.rl`).
"""

from importlib import import_module as _import_module

from . import rl  # noqa: E402,F401  (registers the RL task ids)

#: public name -> the module it lives in (imported on first access)
_EXPORTS = {"Estimate": "base", "Estimator": "base", "DEFAULT_ESTIMATE": "base", "Health": "health",
            "SwitchOff": "health", "make": "registry", "get": "registry", "register": "registry",
            "available": "registry", "ENTRY_POINT_GROUP": "registry", "FisherResult": "fisher",
            "fisher_information": "fisher", "crlb_for_simulation": "fisher"}

__all__ = ["Estimate", "Estimator", "Health", "SwitchOff", "DEFAULT_ESTIMATE", "make", "get", "register",
           "available", "ENTRY_POINT_GROUP", "FisherResult", "fisher_information", "crlb_for_simulation"]


def __getattr__(name: str):
    """A public name (:data:`_EXPORTS`) or a submodule (``estimators.experiments``), imported on first access."""
    module = _EXPORTS.get(name)
    if module is not None:
        value = getattr(_import_module(f"{__name__}.{module}"), name)
    elif not name.startswith("_"):
        try:
            value = _import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
