"""What an estimator is told about the parameters it does not estimate: a value, or a mean and a std.

The one parser behind ``vehicle-estimation run/estimate --known NAME=VALUE[+-STD],...`` and the sweep
spec's ``known`` table. A known value is a positive finite number (told exactly) or a ``(mean, std)``
tuple, both positive and finite (told with an uncertainty: the estimators estimate the parameter with
that prior, see :class:`Uncertain`); the value (mean) of a signed offset (``b_r, b_ay, b_delta``) may be
zero or negative, its std is absolute. Errors are :class:`KnownError` (a ``ValueError``)
whose message names the parameter and the value; the callers prefix where it came from (an option,
a spec key).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np

from vehicle_env.errors import VehicleEstimationError
from vehicle_env.params import ALL_PARAM_NAMES, DEFAULT_PARAMS, FIELD_NAMES, SIGNED_PARAM_NAMES, VehicleParams, per_run_column

from .arguments import per_name, representable_prior

__all__ = ["KnownError", "known_value", "parse_known", "format_known", "check_known_names", "Uncertain",
           "split_uncertain", "known_theta"]

#: the separator of mean and std in text: ``0.55+-0.055``
PM = "+-"


class KnownError(VehicleEstimationError):
    """An invalid known value (the message names the parameter and the value)."""


def _number(v: Any, name: str, what: str) -> float:
    """A positive finite number from a number or its text; ``what`` is "value" or "std" (the value of a signed
    parameter, :data:`vehicle_env.params.SIGNED_PARAM_NAMES`, any finite number)."""
    if isinstance(v, str):
        try:
            x = float(v)
        except ValueError:
            raise KnownError(f"{what} of {name!r} is not a number: {v!r}") from None
    elif isinstance(v, (int, float)) and not isinstance(v, bool):
        x = float(v)
    else:
        raise KnownError(f"{what} of {name!r} is not a number: {v!r}")
    if what == "value" and name in SIGNED_PARAM_NAMES:
        if not math.isfinite(x):
            raise KnownError(f"{what} of {name!r} must be a finite number, got {v!r}")
        return x
    if not math.isfinite(x) or x <= 0:
        raise KnownError(f"{what} of {name!r} must be a positive finite number, got {v!r}")
    return x


def known_value(name: str, value: Any) -> float | tuple[float, float]:
    """One known value, normalised: ``float`` (told exactly) or ``(mean, std)`` (told with an uncertainty).

    Accepts a number, a pair ``(mean, std)`` / ``[mean, std]``, or text ``"VALUE"`` / ``"MEAN+-STD"``.
    """
    if isinstance(value, str):
        mean, pm, std = value.partition(PM)
        if pm:
            return _prior(name, _number(mean.strip(), name, "value"), _number(std.strip(), name, "std"))
        return _number(value.strip(), name, "value")
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise KnownError(f"{name!r} must be a value or [mean, std], got {value!r}")
        return _prior(name, _number(value[0], name, "value"), _number(value[1], name, "std"))
    return _number(value, name, "value")


def _prior(name: str, mean: float, std: float) -> tuple[float, float]:
    """A mean and std told with an uncertainty become a prior: one float64 must hold (the estimators' rule)."""
    if name in SIGNED_PARAM_NAMES:          # absolute std: nothing to represent beyond a finite number
        return mean, std
    try:
        representable_prior(np.array([[mean]]), np.array([[std / mean]]), (name,), "the mean", "the std / mean")
    except ValueError as exc:
        raise KnownError(str(exc)) from None
    return mean, std


def parse_known(text: str, valid: Sequence[str] | None = None) -> dict:
    """``"CA=0.55+-0.055,lf=1.5"`` -> ``{"CA": (0.55, 0.055), "lf": 1.5}``: ``NAME=VALUE`` (exactly known)
    or ``NAME=MEAN+-STD`` (known with an uncertainty). ``valid``: the allowed names (default every
    vehicle parameter)."""
    if valid is None:
        valid = ALL_PARAM_NAMES
    out: dict = {}
    if not text.strip():
        return out
    for item in text.split(","):
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise KnownError(f"malformed item {item!r}; expected NAME=VALUE or NAME=MEAN+-STD, "
                             "e.g. CA=0.55+-0.055")
        if name not in valid:
            raise KnownError(f"unknown parameter {name!r}; valid names are {', '.join(valid)}")
        if name in out:
            raise KnownError(f"parameter {name!r} given twice")
        out[name] = known_value(name, value)
    return out


def check_known_names(known: Mapping, model: str, names: Sequence[str], estimate: Sequence[str]) -> None:
    """The names of what an estimator is told must be parameters of its model that it does not estimate:
    :class:`KnownError` otherwise (the one rule of ``run/estimate --known`` and the sweep spec's ``known``)."""
    for n in known:
        if n not in names:
            raise KnownError(f"unknown parameter {n!r} for the {model} model; valid names are {', '.join(names)}")
        if n in estimate:
            raise KnownError(f"{n!r} is estimated (estimate = {list(estimate)}): a parameter is either estimated "
                             "or known")


def format_known(known: Mapping, order: Sequence[str] | None = None) -> str:
    """The inverse of :func:`parse_known`: ``{"CA": (0.55, 0.055), "lf": 1.5}`` -> ``"CA=0.55+-0.055,lf=1.5"``
    (names in ``order`` when given; numbers as ``repr``, so the text parses back to the same floats)."""
    names = [n for n in order if n in known] if order is not None else list(known)

    def one(v) -> str:
        return f"{float(v[0])!r}{PM}{float(v[1])!r}" if isinstance(v, tuple) else repr(float(v))

    return ",".join(f"{n}={one(known[n])}" for n in names)


class Uncertain(NamedTuple):
    """A known parameter with an uncertainty: ``known={"CA": Uncertain(0.55, 0.055)}`` (or the plain tuple
    ``(0.55, 0.055)``); ``mean`` and ``std`` are numbers or ``(B,)`` arrays (one per run)."""

    mean: Any
    std: Any


def split_uncertain(known, batch: int, valid: Sequence[str]) -> tuple[Any, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Separate the known parameters given with an uncertainty from the exactly known ones.

    The rule (fixed, never a shape guess): a value that is a Python ``tuple`` (or an :class:`Uncertain`)
    is ``(mean, std)``; a list or an array is per-run values (as always). Returns ``(known without them,
    {name: (mean (B,), std (B,))})``; ``ValueError`` naming the parameter, the run and the value when a
    mean is not positive and finite or a std is not ``> 0`` and finite (an exactly known value is a
    plain number).
    """
    if not isinstance(known, Mapping):
        return known, {}
    plain, unc = {}, {}
    for name, value in known.items():
        if not isinstance(value, tuple):
            plain[name] = value
            continue
        if name not in valid:
            raise ValueError(f"known: unknown parameter name {name!r} for this model; valid names are "
                             f"{list(valid)}")
        if len(value) != 2:
            raise ValueError(f"known[{name!r}] as a tuple must be (mean, std), got {value!r}")
        out = [per_run_column(v, batch, f"known[{name!r}] {what}",
                              sign="finite" if what == "mean" and name in SIGNED_PARAM_NAMES else "positive",
                              hint=" (an exactly known value is a plain number)" if what == "std" else "")
               for what, v in zip(("mean", "std"), value)]
        unc[name] = (out[0], out[1])
        plain[name] = out[0]
    return plain, unc


def known_theta(known, names: Sequence[str], batch: int) -> np.ndarray:
    """Full theta rows ``(batch, len(names))`` of the known (not estimated) parameters.

    ``known`` is ``None`` (default vehicle), a ``VehicleParams``, or a mapping whose
    values are scalars or ``(batch,)`` arrays (one vehicle per run); missing names
    take the default vehicle. Every value must be positive and finite (the error
    names the parameter, the run and the value; a signed offset any finite number), except ``J``: absent, ``None`` or NaN
    means "derived from ``lf, lr, m``" (NaN in the returned column, per run).
    """
    names = tuple(names)
    if known is None or isinstance(known, VehicleParams):
        row = VehicleParams.from_any(known).theta(names)
        return np.broadcast_to(row, (batch, len(names))).copy()
    if not isinstance(known, Mapping):
        raise ValueError(f"known must be a VehicleParams, a mapping or None, got {type(known).__name__}")
    valid = FIELD_NAMES if any(n in names for n in FIELD_NAMES[len(ALL_PARAM_NAMES):]) else ALL_PARAM_NAMES
    unknown = [n for n in known if n not in valid]
    if unknown:
        raise ValueError(f"known: unknown parameter name(s) {unknown}; valid names are {list(valid)}")
    out = np.full((batch, len(names)), np.nan)
    for signed, group in ((False, tuple(n for n in names if n != "J" and n not in SIGNED_PARAM_NAMES)),
                          (True, tuple(n for n in names if n in SIGNED_PARAM_NAMES))):
        if not group:
            continue
        sub = {n: v for n, v in known.items() if n in group and v is not None}
        cols = [names.index(n) for n in group]
        out[:, cols] = per_name(sub, batch, group, "known", default=DEFAULT_PARAMS.theta(group), positive=not signed)
    if "J" in names and known.get("J") is not None:
        out[:, names.index("J")] = per_run_column(known["J"], batch, "known['J']", nan_ok=True)
    return out
