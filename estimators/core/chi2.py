"""Chi-square quantiles without ``scipy.stats`` (importing it costs about a second of every start): the health
monitor's NIS bounds and gate (:mod:`estimators.core.health`) and the metrics' intervals use them."""

from __future__ import annotations

import numpy as np

# scipy is imported in the functions that need it (`import estimators` stays free of scipy).

__all__ = ["chi2_ppf", "chi2_isf"]


def chi2_ppf(q, df) -> np.ndarray:
    """``scipy.stats.chi2.ppf(q, df)`` for ``0 < q < 1``: its own formula, ``2 gammaincinv(df / 2, q)``, through
    ``scipy.special`` (the same numbers; importing ``scipy.stats`` costs about a second, every run)."""
    from scipy.special import gammaincinv

    return 2 * gammaincinv(np.asarray(df, dtype=float) / 2, q)


def chi2_isf(p, df) -> np.ndarray:
    """``scipy.stats.chi2.isf(p, df)`` for ``0 < p < 1``: its own formula, ``chdtri(df, p)`` (see :func:`chi2_ppf`)."""
    from scipy.special import chdtri

    return chdtri(df, p)
