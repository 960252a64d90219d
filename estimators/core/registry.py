"""Estimator registry: built-ins and third-party plugins by name.

``make(name, **kwargs)`` builds an estimator. Third-party packages add their own
through the entry-point group ``vehicle_estimation.estimators``; the entry point
names the estimator and points at a subclass of :class:`estimators.core.base.Estimator`
(or any callable taking the same keyword arguments)::

    # pyproject.toml of a plugin package
    [project.entry-points."vehicle_estimation.estimators"]
    my-filter = "my_package.filters:MyFilter"

A plugin estimator then works everywhere a built-in works (the CLI, the
subscription wrapper, the cascade and the sweeps).
"""

from __future__ import annotations

from importlib import import_module
from importlib.metadata import entry_points
from typing import Any, Callable, Mapping, Sequence

ENTRY_POINT_GROUP = "vehicle_estimation.estimators"

#: built-in name -> "module:attribute" (imported on first use)
_BUILTINS: dict[str, str] = {
    "dekf": "estimators.filters.dual.ekf:DualEKF",
    "dukf": "estimators.filters.dual.ukf:DualUKF",
    "pf-ukf": "estimators.filters.pf_ukf.filter:LiuWestPFUKF",
    "jekf": "estimators.filters.joint.filters:JointEKF",
    "jukf": "estimators.filters.joint.filters:JointUKF",
    "dekf-paper": "estimators.filters.dual.ekf:PaperDualEKF",
    "dukf-paper": "estimators.filters.dual.ukf:PaperDualUKF",
}
_registered: dict[str, Callable] = {}
_plugins_loaded = False


def register(name: str, factory: Callable | str, *, overwrite: bool = False) -> None:
    """Register an estimator class / factory (or a ``"module:attr"`` string) under ``name``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"estimator name must be a non-empty string, got {name!r}")
    if not overwrite and (name in _registered or name in _BUILTINS):
        raise ValueError(f"an estimator named {name!r} is already registered")
    _registered[name] = factory


def _load_plugins() -> None:
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name not in _registered and ep.name not in _BUILTINS:
            _registered[ep.name] = ep.value


def available() -> list[str]:
    """Names of all estimators: built-ins first, then registered plugins."""
    _load_plugins()
    return list(_BUILTINS) + sorted(n for n in _registered if n not in _BUILTINS)


def _resolve(spec: Callable | str) -> Callable:
    if callable(spec):
        return spec
    module, _, attr = spec.partition(":")
    obj = import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def get(name: str) -> Callable:
    """The estimator class / factory registered as ``name``."""
    _load_plugins()
    spec = _registered.get(name, _BUILTINS.get(name))
    if spec is None:
        raise ValueError(f"unknown estimator {name!r}; available estimators are {available()}")
    return _resolve(spec)


def make(name: str, **kwargs):
    """Build the estimator ``name`` with ``kwargs`` (see :class:`estimators.core.base.Estimator`).

    Args:
        name: a built-in (``"dukf"``, ``"dekf"``, ``"pf-ukf"``, ``"jukf"``, ``"jekf"``, the paper variants) or a
            registered plugin (:func:`available` lists them).
        **kwargs: the estimator's keywords (``model``, ``estimate``, ``known``, ``batch_size`` ``B``, noise
            levels, options).

    Returns:
        Estimator: ``B`` filters; call ``reset`` before ``step``.

    Raises:
        ValueError: an unknown name (naming it and the available ones) or a bad keyword value.
    """
    return get(name)(**kwargs)


def check_settings(name: str, settings: Mapping[str, Any], model, estimate: Sequence[str] | None = None):
    """Check the keyword settings of the estimator ``name`` for ``model`` without running it (a sweep spec's
    ``estimator_options``): an :class:`~estimators.core.base.Estimator` class checks them itself
    (:meth:`~estimators.core.base.Estimator.check_settings`: the options through its options class, the noise
    settings by the constructor's rules); a plugin factory that is not one can only be built once to see.
    ``TypeError`` / ``ValueError`` as the constructor would raise them."""
    factory = get(name)
    checker = getattr(factory, "check_settings", None)
    if callable(checker):
        return checker(settings, model, estimate)
    return factory(model=model, estimate=estimate, batch_size=1, **settings)
