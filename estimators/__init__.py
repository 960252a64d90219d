"""estimators: batched dual/joint Kalman and particle filters for vehicle state and parameter estimation.

>>> import estimators
>>> est = estimators.make("dukf", model="four-wheel", batch_size=4)
>>> estimate = est.reset(theta0={"m": 1500, "Cx": 1.8e5, "Cy": 4e4})

The library: :mod:`estimators.core` (the interface, containers, health, argument rules, registry),
:mod:`estimators.kernels` (the compiled backend's shared pieces), :mod:`estimators.filters` (the built-in
filters, each family's numpy reference beside its kernel) and :mod:`estimators.analysis` (Fisher
information and Cramér-Rao bounds, metrics, logs, the cascade, the subscription wrappers). The
applications (:mod:`estimators.apps`: the command line, experiments, sweeps, RL tasks, benchmarks) sit
above it and are never imported by it; the RL task ids are registered by ``import estimators.apps.rl``.

The names below are imported on first use (so that ``vehicle-estimation --help`` or a command that needs
none of them does not import numpy's and scipy's machinery).
"""

from importlib import import_module as _import_module

#: public name -> the module it lives in (imported on first access)
_EXPORTS = {"Estimate": "estimators.core.types", "EstimateSequence": "estimators.core.types",
            "Estimator": "estimators.core.base", "DEFAULT_ESTIMATE": "estimators.core.base",
            "Health": "estimators.core.health", "SwitchOff": "estimators.core.health",
            "Uncertain": "estimators.core.known", "make": "estimators.core.registry",
            "get": "estimators.core.registry", "register": "estimators.core.registry",
            "available": "estimators.core.registry", "ENTRY_POINT_GROUP": "estimators.core.registry",
            "VehicleEstimationError": "vehicle_env.errors", "FisherResult": "estimators.analysis.fisher.model",
            "fisher_information": "estimators.analysis.fisher.model",
            "crlb_for_simulation": "estimators.analysis.fisher.model", "Prior": "estimators.core.types",
            # the options objects (one per estimator family)
            "EstimatorOptions": "estimators.core.options", "SigmaPoints": "estimators.filters.gaussian",
            "DualOptions": "estimators.filters.dual.options", "DualUKFOptions": "estimators.filters.dual.options",
            "DualEKFOptions": "estimators.filters.dual.options",
            "JointEKFOptions": "estimators.filters.joint.options",
            "JointUKFOptions": "estimators.filters.joint.options",
            "PFUKFOptions": "estimators.filters.pf_ukf.options"}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    """A public name (:data:`_EXPORTS`) or a subpackage (``estimators.filters``), imported on first access."""
    module = _EXPORTS.get(name)
    if module is not None:
        value = getattr(_import_module(module), name)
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
