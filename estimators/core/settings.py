"""The options and settings checks of an estimator class (a mixin of :class:`~estimators.core.base.Estimator`): its
defaults, the flat keywords, a sweep spec's settings checked without building one, the memory check."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from vehicle_env.models import VehicleModel, make_model

from .arguments import ArgumentError, backend_arg, per_name
from .limits import check, estimator_bytes
from .options import EstimatorOptions
from .params import DEFAULT_ESTIMATE, NOISE_SETTINGS, estimate_names, noise_settings

__all__ = ["Settings"]


class Settings:
    """Class-level option handling of the estimators (needs ``options_class``, ``default_options``,
    ``param_rate``)."""

    @classmethod
    def defaults(cls) -> EstimatorOptions:
        """This estimator's default options (:attr:`default_options`, else its family's :attr:`options_class`)."""
        return cls.default_options if cls.default_options is not None else cls.options_class()

    @classmethod
    def _options_of(cls, options, flat: Mapping[str, Any]) -> EstimatorOptions:
        if "CA" in flat or "J" in flat:
            raise TypeError(f"{cls.__name__}: CA= and J= are no longer estimator arguments; they are "
                            "parameters: pass known={'CA': ..., 'J': ...} (J absent = derived from lf, lr, m) "
                            "or estimate them (estimate=(..., 'CA'))")
        unknown = sorted(k for k in flat if k not in cls.options_class.keys())
        if unknown:
            raise TypeError(f"{cls.__name__}: unexpected keyword argument(s) {unknown}")
        return cls.options_class.build(options, flat, cls.defaults())

    @classmethod
    def check_settings(cls, settings: Mapping[str, Any], model: VehicleModel,
                       estimate: Sequence[str] | None = None) -> EstimatorOptions:
        """Check keyword settings of this estimator without building one (a sweep spec's ``estimator_options``):
        the options through :attr:`options_class` and the noise settings (``process_noise``, ``measurement_noise``,
        their ``*_cov``, ``param_noise``, ``input_noise``, ``input_walk``), ``backend`` and the estimator's tyre
        (``tyre``, ``layout``: its model, with the estimated names ``estimate`` checked against it) by the rules the
        constructor applies, for one run of ``model``. Returns the options; ``TypeError`` for a key the constructor does not take, ``ValueError``
        (the project's) for a bad value."""
        settings = dict(settings)
        tyre, layout = settings.pop("tyre", None), settings.pop("layout", None)
        if tyre is not None or layout is not None:    # the estimator's model, by the constructor's rules
            model = make_model(model.name, dt=model.dt, sensor=model.sensor, substeps=model.substeps,
                               tyre=tyre or "linear", layout=layout)
        if estimate is not None:
            estimate_names(estimate, model)
        noise = {k: settings.pop(k) for k in NOISE_SETTINGS if k in settings}
        backend_arg(settings.pop("backend", None))
        inputs = {k: settings.pop(k) for k in ("input_noise", "input_walk") if k in settings}
        options = cls._options_of(None, settings)
        names = tuple(DEFAULT_ESTIMATE[model.name] if estimate is None else estimate)
        cls.check_size(model, 1, len(names), options)
        noise_settings(model, 1, names, **noise, param_rate=cls.param_rate[model.name])
        if inputs:
            s = per_name(inputs.get("input_noise", 0.0), 1, model.input_names, "input_noise", nonnegative=True)
            if s.any() and not cls.supports_input_noise:
                raise ArgumentError(f"input_noise: the {cls.name!r} estimator has no latent input yet; use 'dukf', "
                                    "'dekf', 'jukf' or 'jekf'")
            if "input_walk" in inputs:
                per_name(inputs["input_walk"], 1, model.input_names, "input_walk", nonnegative=True)
        return options

    @classmethod
    def check_size(cls, model: VehicleModel, batch: int, k: int, options: EstimatorOptions) -> None:
        """Refuse a batch whose arrays cannot fit in this machine's memory (:mod:`estimators.core.limits`), before
        anything is allocated: ``ValueError`` naming ``batch_size`` (and ``num_particles``, ``nis_window``), the
        size and the limit."""
        particles, window = int(getattr(options, "num_particles", 0)), options.nis_window
        what = f"batch_size={batch}" + (f" with num_particles={particles}" if particles else "") + \
            (f" and nis_window={window}" if window != 100 else "")
        check(estimator_bytes(model.name, batch, k, particles, window), f"{what}: a {cls.__name__} of "
              f"{batch} runs", "choose a smaller batch_size" + (" or num_particles" if particles else "")
              + (" or nis_window" if window != 100 else ""))

