"""Compiled :mod:`estimators.core.innovations` of one run (the numpy functions are the reference): the whitened
innovation and log-determinant of the used channels, and the windowed Ljung-Box statistic."""

from __future__ import annotations

import math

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
def ljung_box_max(buf, o, W, nz, newest, lags):
    """Largest zero-mean Ljung-Box ``Q`` over the channels of the ring buffer ``buf[o + slot * nz + c]`` (``W`` slots,
    newest ``newest``), as :func:`estimators.core.innovations.ljung_box` of its time order."""
    n = W
    best = 0.0
    for c in range(nz):
        c0 = 0.0
        for j in range(W):
            v = buf[o + ((newest + 1 + j) % W) * nz + c]
            c0 += v * v
        if not (c0 > 0.0):
            continue
        acc = 0.0
        for k in range(1, lags + 1):
            ck = 0.0
            for j in range(k, W):
                ck += buf[o + ((newest + 1 + j) % W) * nz + c] * buf[o + ((newest + 1 + j - k) % W) * nz + c]
            acc += ck * ck / (n - k)
        q = n * (n + 2.0) * acc / (c0 * c0)
        if q > best:
            best = q
    return best
