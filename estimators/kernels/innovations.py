"""Compiled :mod:`estimators.core.innovations` of one run (the numpy functions are the reference): the whitened
innovation and log-determinant of the used channels, and the windowed Ljung-Box statistic."""

from __future__ import annotations

import math

from ..core.innovations import EMPTY_ENERGY
from ._nb import njit


@njit
def whiten(y, S, obs, accepted, L, e):
    """``e`` = the whitened innovation ``L^-1 y`` of the channels used (``obs`` and ``accepted``; others 0), ``L (nz,
    nz)`` scratch for the Cholesky factor of ``S`` restricted to them. Returns ``(ok, log det S, dof used)``; ``ok``
    False where ``S`` (restricted) is not positive definite or not finite: the numpy reference does that step."""
    nz = y.shape[0]
    dof = 0
    for i in range(nz):
        e[i] = 0.0
        for j in range(nz):
            L[i, j] = 0.0
    if not accepted:
        return True, 0.0, 0
    logdet = 0.0
    for i in range(nz):
        if not obs[i]:
            continue
        dof += 1
        s = S[i, i]
        for k in range(i):
            if obs[k]:
                s -= L[i, k] * L[i, k]
        if not (s > 0.0) or not math.isfinite(s):
            return False, 0.0, 0
        d = math.sqrt(s)
        L[i, i] = d
        logdet += 2.0 * math.log(d)
        for r in range(i + 1, nz):
            if obs[r]:
                t = S[r, i]
                for k in range(i):
                    if obs[k]:
                        t -= L[r, k] * L[i, k]
                L[r, i] = t / d
        v = y[i]
        for k in range(i):
            if obs[k]:
                v -= L[i, k] * e[k]
        e[i] = v / d
    return True, logdet, dof


@njit
def white_step(df, o, Ww, nz, lags, e, used):
    """:meth:`estimators.core.health.HealthMonitor._white_step` of one run on its dynamic floats ``df`` from ``o``:
    ``[slot, filled, c ((lags + 1) * nz), ring (Ww * nz)]``. Enters ``e`` (0 where not ``used``). Returns: window
    full."""
    pos = int(df[o])
    co = o + 2
    bo = co + (lags + 1) * nz
    for c in range(nz):
        old = df[bo + pos * nz + c]
        for k in range(lags + 1):
            df[co + k * nz + c] = df[co + k * nz + c] - old * df[bo + ((pos + k) % Ww) * nz + c]
    for c in range(nz):
        v = e[c] if used else 0.0
        if not math.isfinite(v):
            v = 0.0
        df[bo + pos * nz + c] = v
    for c in range(nz):
        new = df[bo + pos * nz + c]
        for k in range(lags + 1):
            df[co + k * nz + c] = df[co + k * nz + c] + new * df[bo + ((pos - k) % Ww) * nz + c]
    df[o] = (pos + 1) % Ww
    df[o + 1] = min(df[o + 1] + 1.0, float(Ww))
    return df[o + 1] >= Ww


@njit
def white_q(df, o, Ww, nz, lags):
    """:meth:`estimators.core.health.HealthMonitor._white_q` of one run: the largest Ljung-Box statistic over the
    channels, from the lag sums."""
    co = o + 2
    n = Ww
    best = 0.0
    for c in range(nz):
        c0 = df[co + c]
        acc = 0.0
        for j in range(lags):
            ck = df[co + (j + 1) * nz + c]
            acc = acc + ck * ck / (n - (j + 1))
        q = n * (n + 2.0) * acc / (c0 * c0) if c0 > EMPTY_ENERGY * n else 0.0
        if q > best:
            best = q
    return best
