"""Metrics over the arrays an estimation run returns.

All functions are pure and batch-first: time is the first axis of traces
``(T, B, ...)`` where given, runs are ``B``. They are usable from Python
without the CLI::

    from estimators.analysis import metrics
    metrics.error_pct(final, true)                      # signed, 100 (final - true) / true; NaN where true = 0
    metrics.convergence_time(t, trace, true, tol=0.02)  # first time after which |rel. error| <= tol
    metrics.nees(x_est, P, x_true)                      # (T, B)
    metrics.chi2_interval(dof, n_samples)               # bounds of an averaged NEES/NIS
    metrics.coverage(errors, stds, levels)              # empirical vs nominal coverage (calibration)
"""

from __future__ import annotations

import numpy as np

from ..core.chi2 import chi2_isf, chi2_ppf  # noqa: F401  (the chi-square quantiles: one home, in core)

# scipy is imported in the function that needs it (`import estimators` stays free of scipy).

#: relative band that counts as "converged" (the paper's convergence criterion is not stated; 2 % is ours)
CONVERGENCE_TOL = 0.02


def error_pct(final, true) -> np.ndarray:
    """Signed relative error in percent ``100 (final - true) / true`` (broadcasts).

    Where ``true`` is 0 (a sensor offset that is absent) a relative error is undefined: NaN there, without a
    division warning (the JSON outputs write it as ``null``, noted under ``non_finite``); the absolute error
    ``final - true``, in the parameter's unit, is what to report for such a parameter."""
    final = np.asarray(final, dtype=float)
    true = np.asarray(true, dtype=float)
    zero = true == 0
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 100.0 * (final - true) / np.where(zero, 1.0, true)
    return np.where(zero, np.nan, out)


def convergence_time(t, trace, true, tol: float = CONVERGENCE_TOL) -> np.ndarray:
    """First time after which the estimate stays within ``±tol`` (relative) of the truth.

    Args:
        t: ``(T,)`` times.
        trace: ``(T, ...)`` estimates over time (e.g. ``(T, B)``).
        true: truth, broadcastable to ``trace[0]``.
    Returns:
        ``trace.shape[1:]`` times; NaN where the estimate is outside the band at the end
        (never converged).
    """
    t = np.asarray(t, dtype=float)
    trace = np.asarray(trace, dtype=float)
    if trace.shape[0] != t.shape[0]:
        raise ValueError(f"trace has {trace.shape[0]} time steps but t has {t.shape[0]}")
    inside = np.abs(trace - np.asarray(true, dtype=float)) <= tol * np.abs(np.asarray(true, dtype=float))
    # index of the last step outside the band; converged from the step after it
    outside_rev = ~inside[::-1]
    any_out = outside_rev.any(axis=0)
    last_out = t.shape[0] - 1 - np.argmax(outside_rev, axis=0)
    first_in = np.where(any_out, last_out + 1, 0)
    out = np.where(first_in < t.shape[0], t[np.minimum(first_in, t.shape[0] - 1)], np.nan)
    return out


def converged(final, true, tol: float = CONVERGENCE_TOL) -> np.ndarray:
    """Bool: every parameter's final value within ``±tol`` of the truth (last axis = parameters)."""
    rel = np.abs(np.asarray(final, float) - np.asarray(true, float)) / np.abs(np.asarray(true, float))
    return np.all(rel <= tol, axis=-1)


def region_of_convergence(offsets, final, true, tol: float = CONVERGENCE_TOL) -> np.ndarray:
    """Success rate per initial-guess offset.

    Args:
        offsets: ``(G,)`` relative offsets of the initial guess (e.g. -0.5 ... 1.0).
        final: ``(G, S, k)`` final estimates for each offset and seed.
        true: ``(k,)`` truth.
    Returns:
        ``(G,)`` share of the ``S`` seeds whose every parameter converged within ``tol``.
    """
    final = np.asarray(final, dtype=float)
    if final.shape[0] != len(offsets):
        raise ValueError(f"final has {final.shape[0]} offsets, offsets has {len(offsets)}")
    return converged(final, true, tol).mean(axis=-1)


def divergence_rate(diverged) -> float:
    """Share of runs flagged as diverged; ``diverged (B,)`` bool."""
    return float(np.mean(np.asarray(diverged, dtype=bool)))


def state_rmse(x_est, x_true, axis: int = 0) -> np.ndarray:
    """Root-mean-square state error over ``axis`` (time by default): ``(T, B, nx) -> (B, nx)``."""
    return np.sqrt(np.mean((np.asarray(x_est, float) - np.asarray(x_true, float)) ** 2, axis=axis))


def state_mae(x_est, x_true, axis: int = 0) -> np.ndarray:
    """Mean absolute state error over ``axis`` (the paper's Table II "mean error"): ``(T, B, nx) -> (B, nx)``."""
    return np.mean(np.abs(np.asarray(x_est, float) - np.asarray(x_true, float)), axis=axis)


def nees(x_est, P, x_true) -> np.ndarray:
    """Normalised estimation error squared ``e' P^-1 e``: ``(..., n), (..., n, n) -> (...)``."""
    e = np.asarray(x_true, float) - np.asarray(x_est, float)
    sol = np.linalg.solve(np.asarray(P, float), e[..., None])[..., 0]
    return np.einsum("...i,...i->...", e, sol)


def nis(innovation, S) -> np.ndarray:
    """Normalised innovation squared ``y' S^-1 y``: ``(..., nz), (..., nz, nz) -> (...)``."""
    return nees(np.zeros_like(np.asarray(innovation, float)), S, innovation)


def chi2_interval(dof: int, n_samples: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided interval of the *average* of ``n_samples`` independent chi-square(``dof``) values.

    The sum of ``N`` chi-square(``dof``) values is chi-square(``N dof``), so the
    average lies in ``chi2.ppf([a/2, 1-a/2], N dof) / N`` with probability ``confidence``.
    """
    a = 1.0 - confidence
    lo, hi = chi2_ppf(np.array([a / 2, 1 - a / 2]), n_samples * dof)
    return float(lo / n_samples), float(hi / n_samples)


def coverage(errors, stds, levels=(0.5, 0.68, 0.8, 0.9, 0.95, 0.99)) -> np.ndarray:
    """Empirical coverage of the nominal Gaussian intervals ``|error| <= z_level * std``.

    ``errors``, ``stds``: broadcastable arrays over runs (first axis) and anything else (e.g. parameters);
    pass 1-D arrays to pool everything. ``levels (L,)`` nominal two-sided probabilities in (0, 1), ``z_level``
    the standard-normal quantile (1.96 for 0.95). Returns ``(L, ...)``: for each level the fraction of runs
    (along axis 0) inside the interval, NaN samples left out (NaN where there is none). A calibrated estimator
    gives ``coverage ~ levels``.
    """
    from scipy.stats import norm

    e, s = np.broadcast_arrays(np.abs(np.asarray(errors, dtype=float)), np.asarray(stds, dtype=float))
    lv = np.asarray(levels, dtype=float).reshape(-1)
    if not np.all((lv > 0) & (lv < 1)):
        raise ValueError(f"levels must lie strictly between 0 and 1, got {levels!r}")
    if np.any(s < 0):
        raise ValueError("stds must be non-negative")
    valid = np.isfinite(e) & np.isfinite(s)
    q = norm.ppf(0.5 + 0.5 * lv).reshape((-1,) + (1,) * e.ndim)
    inside = (e[None] <= q * s[None]) & valid[None]
    n = valid.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, inside.sum(axis=1) / np.maximum(n, 1), np.nan)
