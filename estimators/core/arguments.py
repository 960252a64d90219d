"""Parsing of the estimators' arguments into batch-first arrays, with one fixed rule per form.

An estimator runs ``B`` filters; most of its settings can be one value for all
runs or one value per run. The accepted forms never depend on a guess from the
shape (``B`` may well equal the number of parameters or channels):

* **per name** (parameters, state or measurement channels: ``names``, ``k`` of them):
  a scalar (every name, every run); a 1-D sequence of ``k`` values (one per
  name, every run); a 2-D ``(B, k)`` array (one row per run); or a mapping
  ``{name: scalar or (B,) array}`` (per-run values by name; missing names take
  the default where there is one). A 1-D array is *always* per name.
* **covariance**: a ``(n, n)`` matrix (every run) or ``(B, n, n)`` (one per run),
  symmetric positive semi-definite (definite where a Cholesky is needed).

Errors are :class:`ArgumentError` (a ``ValueError``, under the project's ``VehicleEstimationError``) naming
the argument, the name/row and the value. The rules of the estimators' scalar options (the NIS window and
levels, the decay) are here too, each one function that every entry point calls.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from vehicle_env.errors import VehicleEstimationError
from vehicle_env.params import check_real, per_run_column

__all__ = ["ArgumentError", "per_name", "covariance", "names_arg", "rows_arg", "representable_prior", "noise_variance",
           "PRIOR_ROOM", "BACKENDS", "backend_arg", "nis_window_arg", "nis_level_arg", "gate_level_arg",
           "unit_interval_arg", "prior_names_arg"]



class ArgumentError(VehicleEstimationError):
    """An argument refused: the message names it (and the name, the run) and the value."""


#: the backends an estimator may run on: the numpy reference and the compiled kernels
BACKENDS = ("numpy", "numba")

#: the factor by which an estimate may move from its prior mean before the health monitor calls it implausible
#: (:class:`estimators.core.health.HealthMonitor`'s ``max_ratio``): a prior must stay representable over that room
PRIOR_ROOM = 100.0


def _fmt_shape(value) -> str:
    try:
        return str(np.shape(value))
    except Exception:  # noqa: BLE001 - only for the message
        return "?"


def per_name(value: Any, batch: int, names: Sequence[str], what: str, default: Any = None, *,
             positive: bool = False, nonnegative: bool = False) -> np.ndarray:
    """``(batch, len(names))`` floats from any of the per-name forms (see the module docstring).

    ``default``: used for ``value=None`` and for names a mapping leaves out (itself any non-mapping
    form); without a default both are errors. ``positive`` / ``nonnegative`` check the values.
    """
    names = tuple(names)
    k = len(names)
    if value is None:
        if default is None:
            raise ArgumentError(f"{what} is required")
        return per_name(default, batch, names, what, positive=positive, nonnegative=nonnegative)
    if isinstance(value, Mapping):
        unknown = [n for n in value if n not in names]
        if unknown:
            raise ArgumentError(f"{what}: unknown name(s) {unknown}; valid names are {list(names)}")
        base = None
        if len(value) < k:
            if default is None:
                missing = [n for n in names if n not in value]
                raise ArgumentError(f"{what}: missing value(s) for {missing}")
            base = per_name(default, batch, names, what)
        out = np.empty((batch, k)) if base is None else base
        for j, n in enumerate(names):
            if n not in value:
                continue
            out[:, j] = per_run_column(value[n], batch, f"{what}[{n!r}]", sign=None)   # the values: checked below
    else:
        if isinstance(value, str):
            raise ArgumentError(f"{what} must be numbers, got the string {value!r}")
        arr = _floats(value, what, "numbers")
        if arr.ndim == 0:
            out = np.full((batch, k), float(arr))
        elif arr.ndim == 1:
            if arr.shape != (k,):
                raise ArgumentError(f"{what} must have one value per name {list(names)} ({k},), got shape {arr.shape}; "
                                 f"per-run values are ({batch}, {k}) or a dict of ({batch},) arrays by name")
            out = np.broadcast_to(arr, (batch, k)).copy()
        elif arr.ndim == 2:
            if arr.shape != (batch, k):
                raise ArgumentError(f"{what} must have shape ({batch}, {k}) (runs x {list(names)}), got shape {arr.shape}")
            out = np.array(arr, dtype=float)
        else:
            raise ArgumentError(f"{what} must be a scalar, ({k},), ({batch}, {k}) or a dict by name, "
                             f"got shape {arr.shape}")
    bad = ~np.isfinite(out)
    if positive:
        bad |= ~(out > 0)
    elif nonnegative:
        bad |= ~(out >= 0)
    if bad.any():
        b, j = np.argwhere(bad)[0]
        need = "positive and finite" if positive else ("finite and >= 0" if nonnegative else "finite")
        where = f", run {b}" if batch > 1 else ""
        raise ArgumentError(f"{what} of {names[j]!r}{where} must be {need}, got {out[b, j]!r}")
    return out


def _floats(value: Any, what: str, numbers: str) -> np.ndarray:
    """``value`` as a float array: real (:func:`vehicle_env.params.check_real`), else "``what`` must be
    ``numbers``"."""
    check_real(value, what)
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ArgumentError(f"{what} must be {numbers}, got {value!r}") from None


def covariance(value: Any, batch: int, n: int, what: str, definite: bool = True) -> np.ndarray:
    """``(batch, n, n)`` covariance matrices from ``(n, n)`` or ``(batch, n, n)``; checked symmetric and
    positive (semi-)definite."""
    if isinstance(value, (str, Mapping)):
        raise ArgumentError(f"{what} must be a ({n}, {n}) or ({batch}, {n}, {n}) covariance matrix, got {value!r}")
    arr = _floats(value, what, "a covariance matrix of numbers")
    if arr.shape == (n, n):
        out = np.broadcast_to(arr, (batch, n, n)).copy()
    elif arr.shape == (batch, n, n):
        out = np.array(arr, dtype=float)
    else:
        raise ArgumentError(f"{what} must be a covariance matrix of shape ({n}, {n}) or ({batch}, {n}, {n}), got "
                         f"shape {arr.shape} (standard deviations go to the matching *_std / *_noise argument)")
    if not np.isfinite(out).all():
        raise ArgumentError(f"{what} must be finite, got {value!r}")
    if not np.allclose(out, np.swapaxes(out, -1, -2), rtol=1e-9, atol=1e-300):
        raise ArgumentError(f"{what} must be symmetric")
    w = np.linalg.eigvalsh(out)
    tol = 1e-12 * np.maximum(np.abs(w).max(axis=-1), 1e-300)
    bad = (w.min(axis=-1) <= 0) if definite else (w.min(axis=-1) < -tol)
    if bad.any():
        b = int(np.argmax(bad))
        kind = "positive definite" if definite else "positive semi-definite"
        raise ArgumentError(f"{what} must be {kind}" + (f" (run {b})" if batch > 1 else "") +
                         f", smallest eigenvalue {w[b].min():.3g}")
    return out


def representable_prior(theta: np.ndarray, rel: np.ndarray, names: Sequence[str], what: str = "theta0",
                        std_what: str = "theta_std0") -> None:
    """Refuse a prior that float64 cannot hold: ``theta (B, k)`` prior means (positive, finite) with relative
    stds ``rel (B, k)`` (positive, finite) become the log-normal ``var(log theta) = log(1 + rel^2)``, and the
    reported covariance is ``theta_i theta_j var``; that variance must be a finite, normal number even after the
    estimate moved :data:`PRIOR_ROOM` times either way (beyond that the health monitor flags the run). Otherwise
    ``ValueError`` naming ``what`` (or ``std_what`` when the std alone overflows), the parameter, the run and the
    representable range."""
    theta, rel = np.asarray(theta, float), np.asarray(rel, float)
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        var = np.log1p(rel * rel)
        sd = np.sqrt(var)
        hi = (theta * PRIOR_ROOM * sd) ** 2
        lo = (theta / PRIOR_ROOM * sd) ** 2
    bad = ~(np.isfinite(hi) & (lo >= np.finfo(float).tiny))
    if not bad.any():
        return
    b, j = (int(i) for i in np.argwhere(bad)[0])
    where = f", run {b}" if theta.shape[0] > 1 else ""
    if not np.isfinite(var[b, j]):
        raise ArgumentError(f"{std_what} of {names[j]!r}{where} is {float(rel[b, j])!r}: the prior variance of log "
                         f"{names[j]} (log(1 + std^2)) overflows float64")
    sd = math.sqrt(float(var[b, j]))
    if sd == 0.0:
        raise ArgumentError(f"{std_what} of {names[j]!r}{where} is {float(rel[b, j])!r}: the prior variance of log "
                         f"{names[j]} (log(1 + std^2)) underflows to 0 in float64")
    top = math.sqrt(float(np.finfo(float).max)) / sd / PRIOR_ROOM
    bottom = math.sqrt(float(np.finfo(float).tiny)) / sd * PRIOR_ROOM
    raise ArgumentError(f"{what} of {names[j]!r}{where} is {float(theta[b, j])!r}: with a relative prior std of "
                     f"{rel[b, j]:g} its variance cannot be represented in float64 (a prior mean must lie between {bottom:.2g} "
                     f"and {top:.2g}, room for the estimate to move {PRIOR_ROOM:g}x included)")


def noise_variance(std: np.ndarray, names: Sequence[str], what: str, definite: bool = False) -> np.ndarray:
    """Variances ``std^2`` of noise standard deviations ``std (B, n)`` (finite, >= 0), refused where float64
    cannot hold them: an overflow, and with ``definite`` (measurement noise, whose covariance must be
    invertible) a variance that is not a positive normal number (0, or a std of 1e-320 whose square
    underflows). ``ValueError`` naming ``what``, the channel and the value."""
    std = np.asarray(std, float)
    with np.errstate(under="ignore", over="ignore"):
        var = std * std
    if definite and np.any(~(var >= np.finfo(float).tiny)):
        b, j = (int(i) for i in np.argwhere(~(var >= np.finfo(float).tiny))[0])
        raise ArgumentError(f"{what} of {names[j]!r} must be positive, its square a normal float64 (a measurement "
                         f"without noise makes the innovation covariance singular), got {float(std[b, j])!r}")
    if np.any(~np.isfinite(var)):
        b, j = (int(i) for i in np.argwhere(~np.isfinite(var))[0])
        raise ArgumentError(f"{what} of {names[j]!r} is {float(std[b, j])!r}: its variance overflows float64")
    return var


def names_arg(value: Any, valid: Sequence[str], what: str, kind: str = "name", given: str | None = None
              ) -> tuple[str, ...]:
    """A tuple of names from a string (one name: ``"Cx"`` means ``("Cx",)``) or a sequence; every name in
    ``valid``, none empty, no repeats, not empty: the one rule of the API's name lists and the command line's
    comma-separated ones (:func:`estimators.apps.cli.common.names_list`). ``what`` names the argument, ``kind``
    what a name is (``"parameter"``, ``"estimator"``), ``given`` how the user wrote the value (default its repr)."""
    if isinstance(value, str):
        names = (value,)
    else:
        try:
            names = tuple(value)
        except TypeError:
            raise ArgumentError(f"{what} must be a {kind} or a sequence of {kind}s from {list(valid)}, got {value!r}"
                                ) from None
    shown = repr(value) if given is None else repr(given)
    if not names:
        raise ArgumentError(f"{what} is empty; choose a non-empty subset of {list(valid)}")
    if any(isinstance(n, str) and not n.strip() for n in names):
        raise ArgumentError(f"{what}: empty name in {shown}; expected {kind}s separated by commas, e.g. "
                            f"{','.join(valid[:2])}")
    bad = [n for n in names if not isinstance(n, str) or n not in valid]
    if bad:
        raise ArgumentError(f"{what}: unknown {kind} {', '.join(map(str, bad))} in {shown}; valid: {', '.join(valid)}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ArgumentError(f"{what}: {', '.join(dup)} given more than once in {shown} (name each {kind} once, "
                            f"not twice)")
    return names


def rows_arg(rows: Any, batch: int, what: str = "rows") -> np.ndarray:
    """A bool mask ``(batch,)`` from ``None`` (all rows), a bool mask or integer row indices."""
    if rows is None:
        return np.ones(batch, dtype=bool)
    arr = np.asarray(rows)
    if arr.dtype == bool:
        if arr.shape != (batch,):
            raise ArgumentError(f"{what} as a mask must have shape ({batch},), got shape {arr.shape}")
        return arr.copy()
    if arr.ndim == 0:
        arr = arr[None]
    if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
        raise ArgumentError(f"{what} must be a bool mask of shape ({batch},) or integer row indices, got {rows!r}")
    if arr.size and (arr.min() < 0 or arr.max() >= batch):
        raise ArgumentError(f"{what} must index rows 0..{batch - 1}, got {arr.tolist()}")
    mask = np.zeros(batch, dtype=bool)
    mask[arr] = True
    return mask


def is_finite_number(v: Any) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def backend_arg(backend: Any) -> str | None:
    """``backend``: one of :data:`BACKENDS` or ``None`` (the default: the kernels where an estimator has them and
    numba is installed, see :func:`estimators.kernels.backend.resolve_backend`); ``ValueError`` otherwise."""
    if backend is not None and backend not in BACKENDS:
        raise ArgumentError(f"backend must be one of {list(BACKENDS)} or None, got {backend!r}")
    return backend


def prior_names_arg(names: Sequence[str], estimated: Sequence[str]) -> None:
    """Prior means given by name (``run --init``, a sweep spec's ``init``) are of estimated parameters only:
    :class:`ArgumentError` naming those that are not and the estimated ones."""
    extra = [n for n in names if n not in estimated]
    if extra:
        raise ArgumentError(f"{', '.join(map(repr, extra))} is not estimated (estimated: {', '.join(estimated)})")


def _real(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def nis_window_arg(window: Any) -> int:
    """The NIS window: an integer >= 2 (steps)."""
    if not _real(window) or not np.isfinite(window) or int(window) != window or window < 2:
        raise ArgumentError(f"nis_window must be an integer >= 2, got {window!r}")
    return int(window)


def nis_level_arg(alpha: Any) -> float:
    """The two-sided level of the NIS consistency test, in ``(0, 1)``."""
    if not (_real(alpha) and 0 < alpha < 1):
        raise ArgumentError(f"NIS test level alpha must be in (0, 1), got {alpha!r}")
    return float(alpha)


def gate_level_arg(alpha: Any) -> float | None:
    """The level of the outlier gate, in ``(0, 1)``, or ``None`` (no gating)."""
    if alpha is not None and not (_real(alpha) and 0 < alpha < 1):
        raise ArgumentError(f"gate_alpha must be in (0, 1) or None (no gating), got {alpha!r}")
    return alpha


def unit_interval_arg(value: Any, what: str) -> float:
    """A number in ``(0, 1]`` (a decay factor, a fraction)."""
    if not (isinstance(value, (int, float, np.integer, np.floating)) and 0.0 < value <= 1.0):
        raise ArgumentError(f"{what} must be in (0, 1], got {value!r}")
    return float(value)
