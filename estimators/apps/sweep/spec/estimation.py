"""What the estimators are told: ``known`` parameters, the prior (``init``, checked with ``vary.init_scale`` and
``vary.prior_std`` against what float64 can hold) and the ``[estimator_options.<name>]`` tables."""

from __future__ import annotations

from typing import Mapping

import numpy as np

from estimators.core.arguments import ArgumentError, prior_names_arg, representable_prior
from estimators.core.base import DEFAULT_THETA_STD0, default_theta
from estimators.core.known import KnownError, check_known_names, known_value
from estimators.core.params import SIGNED_STD0, estimate_names
from estimators.core.registry import check_settings
from vehicle_env.models import make_model

from .values import SpecError, fail
from .vehicles import param_value


def parse_known(data, model: str, names, estimate) -> tuple:
    known = data.get("known")
    if known is None:
        return ()
    if not isinstance(known, Mapping):
        fail("known", 'must be a table: name = value, name = [mean, std] or name = "mean+-std"', known)
    try:
        check_known_names(known, model, names, estimate)
    except KnownError as exc:
        raise SpecError(f"key 'known': {exc}") from None
    out = {}
    for n, v in known.items():
        try:
            out[n] = known_value(n, v)
        except KnownError as exc:
            raise SpecError(f"key 'known.{n}': {exc}") from None
    return tuple((n, out[n]) for n in names if n in out)


def parse_init(data, estimate, vary) -> tuple:
    init = data.get("init")
    if init is None:
        return ()
    if not isinstance(init, Mapping):
        fail("init", "must be a table name = value", init)
    if any(a == "init_scale" for a, _ in vary):
        fail("init", "cannot be combined with vary.init_scale (both set the prior mean)", show=False)
    try:
        prior_names_arg(init, estimate)
    except ArgumentError as exc:
        fail("init", str(exc), show=False)
    out = [(n, param_value("init", n, v)) for n, v in init.items()]
    return tuple(sorted(out, key=lambda nv: estimate.index(nv[0])))


def check_priors(estimate, init: tuple, vary: tuple, vehicles: tuple) -> None:
    """Every run's prior must be one float64 can hold (:func:`estimators.core.arguments.representable_prior`, the
    rule the estimators apply at their reset): checked at the extremes of the prior means (``init``, or
    ``vary.init_scale`` x each vehicle's true value, else the default vehicle) and of ``vary.prior_std``. The
    signed offsets (``b_r, b_ay, b_delta``) have an absolute prior of their own, which no relative std scales."""
    estimate = [n for n in estimate if n not in SIGNED_STD0]
    axes = dict(vary)
    stds = axes.get("prior_std", (DEFAULT_THETA_STD0,))
    scales = axes.get("init_scale")
    fixed = dict(init)
    defaults = dict(zip(estimate, default_theta(estimate)))
    for n in estimate:
        if n in fixed or scales is None:
            means, key = (fixed.get(n, defaults[n]),), "init"
        else:
            truth = [float(v.values.get(n, defaults[n])) for v in vehicles]
            means, key = (min(scales) * min(truth), max(scales) * max(truth)), "vary.init_scale"
        for mean in means:
            for std in (min(stds), max(stds)):
                try:
                    representable_prior(np.array([[mean]]), np.array([[std]]), (n,), "the prior mean",
                                        "vary.prior_std")
                except ValueError as exc:
                    which = "vary.prior_std" if str(exc).startswith("vary.prior_std") else key
                    raise SpecError(f"key {which!r}: {exc}") from None


def check_estimate(data, ests, model: str, sensor: str, estimate, tyre: str) -> None:
    """The estimated names against each estimator's model (its ``estimator_options`` ``tyre`` / ``layout``; the
    constructor's rule and message, :func:`estimators.core.params.estimate_names`); names beyond the classic
    layout (``mu``, the offsets ``b_r, b_ay, b_delta``) need every estimator's full layout, and ``mu`` a plant
    with ``tyre = "magic-formula"`` (a linear-tyre plant has no friction to be the truth)."""
    opts = data.get("estimator_options", {})
    opts = opts if isinstance(opts, Mapping) else {}
    for est in ests:
        o = opts.get(est, {})
        o = o if isinstance(o, Mapping) else {}
        try:
            m = make_model(model, sensor=sensor, tyre=o.get("tyre") or "linear", layout=o.get("layout"))
        except (TypeError, ValueError) as exc:
            raise SpecError(f"key 'estimator_options.{est}': {str(exc).splitlines()[0]}") from None
        try:
            estimate_names(list(estimate), m)
        except ValueError as exc:
            hint = "" if m.layout != "classic" else (f"; the {est} estimator has the classic layout: give it "
                                                     f'[estimator_options.{est}] tyre = "magic-formula" (or '
                                                     'layout = "full")')
            raise SpecError(f"key 'estimate': {str(exc).splitlines()[0]}{hint}") from None
    if "mu" in estimate and tyre != "magic-formula":
        fail("estimate", 'mu needs a plant with saturating tyres (tyre = "magic-formula"): the linear-tyre plant '
                         f"has no friction coefficient, tyre is {tyre!r}", show=False)


def option_value(key, v):
    if isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, list) and all(isinstance(x, (bool, int, float, str)) for x in v):
        return tuple(v)
    if isinstance(v, Mapping) and all(isinstance(x, (bool, int, float, str)) for x in v.values()):
        return tuple(sorted(v.items()))
    fail(key, "must be a number, string, bool, list or table of those", v)


def parse_options(data, ests, model, sensor, estimate) -> tuple:
    opts = data.get("estimator_options", {})
    if not isinstance(opts, Mapping) or not all(isinstance(o, Mapping) for o in opts.values()):
        fail("estimator_options", "must be a table of tables ([estimator_options.<estimator>])", opts)
    out = []
    for est, o in opts.items():
        if est not in ests:
            fail("estimator_options", f"{est!r} is not one of the sweep's estimators ({', '.join(ests)})",
                  show=False)
        items = tuple((k, option_value(f"estimator_options.{est}.{k}", v)) for k, v in sorted(o.items()))
        try:   # an unknown option or a bad value fails here, before any run (the estimator's own rules)
            check_settings(est, option_kwargs(items), make_model(model, sensor=sensor), tuple(estimate))
        except (TypeError, ValueError) as exc:
            raise SpecError(f"key 'estimator_options.{est}': {str(exc).splitlines()[0]}") from None
        out.append((est, items))
    return tuple(out)


def option_kwargs(items) -> dict:
    """Keyword arguments from the normalised ``((key, value), ...)`` of an estimator's options."""
    out = {}
    for k, v in items:
        if isinstance(v, tuple) and v and all(isinstance(x, tuple) and len(x) == 2 for x in v):
            v = dict(v)
        elif isinstance(v, tuple):
            v = list(v)
        out[k] = v
    return out
