"""The options of an estimator: one frozen object per estimator family (as dynamax's ``UKFHyperParams``).

An estimator's arguments are of two kinds: the *problem* (the model, which parameters, what is known, the
batch, the noise levels, per run) and the *options* (how the filter works: its sigma points, its variant of the
dual filter, the health monitor's levels, the switch-off, ...). A family's options are one frozen dataclass,
checked once, in ``__post_init__``, and the one thing every entry point reads:

* the constructor: ``DualUKF(options=DualUKFOptions(state_sigma=SigmaPoints(alpha=0.5)))``, or today's flat
  keywords ``DualUKF(alpha=0.5)``, which :meth:`Options.build` maps onto the options (``est.options`` holds
  the result);
* a mapping, e.g. a sweep spec's ``[estimator_options.<name>]`` table (:meth:`Options.from_mapping`: the
  fields by name, a nested options field as a mapping, or the flat keywords; an unknown key is refused with
  the valid ones listed);
* the compiled kernels' packing (the flags and weights of the kernel's ``g`` vector).

:class:`EstimatorOptions` holds the options every estimator has (:class:`~estimators.core.base.Estimator`);
each family's class adds its own (:mod:`estimators.filters.dual.options`, :mod:`estimators.filters.joint.options`,
:mod:`estimators.filters.pf_ukf.options`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Mapping

from .arguments import ArgumentError, gate_level_arg, nis_level_arg, nis_window_arg, unit_interval_arg
from .health import SwitchOff

__all__ = ["Options", "OptionsError", "EstimatorOptions", "switch_off_arg"]


class OptionsError(ArgumentError):
    """An unknown option, or options that do not fit together (the message names the option and the value)."""


@dataclass(frozen=True)
class Options:
    """Base of the options classes: frozen dataclasses, checked in ``__post_init__``, built by name."""

    #: today's flat keyword -> the dotted path of the field it sets (``"alpha"`` -> ``"state_sigma.alpha"``)
    ALIASES: ClassVar[Mapping[str, str]] = {}

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """Every key :meth:`from_mapping` takes: the fields, then the flat keywords."""
        names = tuple(f.name for f in fields(cls))
        return names + tuple(a for a in cls.ALIASES if a not in names)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], base: "Options | None" = None, what: str = "options") -> "Options":
        """The options ``values`` gives by name (fields, nested options as mappings, or flat keywords), the others
        those of ``base`` (default: the class's defaults). :class:`OptionsError` for a key this class does not
        know (naming ``what``, the key and the valid ones); each value is checked by the class it belongs to."""
        if not isinstance(values, Mapping):
            raise OptionsError(f"{what} must be a mapping of option names to values, got {values!r}")
        unknown = [k for k in values if k not in cls.keys()]
        if unknown:
            raise OptionsError(f"{what}: unknown option(s) {unknown}; valid options are {list(cls.keys())}")
        return (cls() if base is None else base)._with(dict(values), what)

    def _with(self, values: dict, what: str) -> "Options":
        direct: dict = {}
        nested: dict = {}
        for key, value in values.items():
            head, _, rest = self.ALIASES.get(key, key).partition(".")
            if rest:
                nested.setdefault(head, {})[rest] = value
            else:
                direct[head] = value
        changes = {}
        for name, value in direct.items():
            current = getattr(self, name)
            if isinstance(current, Options) and isinstance(value, Mapping):
                value = type(current).from_mapping(value, current, f"{what}.{name}")
            changes[name] = value
        for name, sub in nested.items():
            current = changes.get(name, getattr(self, name))
            changes[name] = type(current).from_mapping(sub, current, f"{what}.{name}")
        return dataclasses.replace(self, **changes) if changes else self

    @classmethod
    def build(cls, options: "Options | Mapping | None" = None, flat: Mapping[str, Any] | None = None,
              base: "Options | None" = None, what: str = "options") -> "Options":
        """The options of a constructor call: ``options`` (an instance of this class or a mapping) on top of
        ``base`` (the estimator's defaults), then the flat keywords ``flat`` on top of that."""
        if isinstance(options, Options):
            if not isinstance(options, cls):
                raise OptionsError(f"options must be a {cls.__name__}, got a {type(options).__name__}")
            out = options
        elif options is None:
            out = cls() if base is None else base
        else:
            out = cls.from_mapping(options, base, what)
        return cls.from_mapping(flat, out, what) if flat else out

    def as_dict(self) -> dict:
        """The fields by name (nested options as dicts)."""
        return {f.name: (v.as_dict() if isinstance(v := getattr(self, f.name), Options) else v) for f in fields(self)}


def switch_off_arg(value) -> SwitchOff | None:
    """``switch_off``: a :class:`SwitchOff`, ``True`` (the default one), a mapping of its fields, or ``None`` /
    ``False`` (never switch off)."""
    if value is True:
        return SwitchOff()
    if value is None or value is False:
        return None
    if isinstance(value, Mapping):
        try:
            return SwitchOff(**value)
        except TypeError:
            raise OptionsError(f"switch_off as a table takes rel_std and hold, got {dict(value)!r}") from None
    if not isinstance(value, SwitchOff):
        raise OptionsError(f"switch_off must be a SwitchOff, True or None, got {value!r}")
    return value


@dataclass(frozen=True)
class EstimatorOptions(Options):
    """The options of every estimator (:class:`~estimators.core.base.Estimator`).

    ``param_noise_decay``: ``gamma``, the parameter random-walk *variance* is multiplied by it each step, in
    ``(0, 1]`` (``None``: the estimator's ``exp(-dt / decay_time)``); ``switch_off``: a :class:`SwitchOff` (or
    ``True`` for the default one) to freeze converged parameters; ``nis_window``, ``nis_alpha``: window (steps,
    an integer >= 2) and two-sided level of the NIS consistency test; ``gate_alpha``: level of the outlier gate
    (``None``: no gating), see :mod:`estimators.core.health`.
    """

    param_noise_decay: float | None = None
    switch_off: SwitchOff | None = None
    nis_window: int = 100
    nis_alpha: float = 1e-3
    gate_alpha: float | None = 1e-9

    def __post_init__(self) -> None:
        if self.param_noise_decay is not None:
            unit_interval_arg(self.param_noise_decay, "param_noise_decay")
        object.__setattr__(self, "switch_off", switch_off_arg(self.switch_off))
        object.__setattr__(self, "nis_window", nis_window_arg(self.nis_window))
        nis_level_arg(self.nis_alpha)
        gate_level_arg(self.gate_alpha)
