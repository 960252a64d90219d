"""Compiled :meth:`estimators.core.health.HealthMonitor.update` of one run (the numpy class is the reference)."""

from __future__ import annotations

import math


from ._nb import njit
from .innovations import white_q, white_step
from .layout import (DF_BELOW, DF_NISSUM, DF_SWT, DF_TRUN, DI_DIV, DI_DOFSUM, DI_FILLED, DI_LEN, DI_MISSING, DI_OVER,
                     DI_PON, DI_REJECTED, DI_REJRUN, DI_REPAIRS, G_DIVW, G_K, G_MAXREJ, G_NZ, G_OFF_GATE, G_OFF_HIGH,
                     G_OFF_LOW, G_SWHOLD, G_SWON, G_SWREL, G_W, G_WHIGH, G_WLAGS, G_WW)

NONFINITE, INCONSISTENT, IMPLAUSIBLE, LOST = 1, 2, 4, 8
LOG_2PI = math.log(2.0 * math.pi)


@njit
def gate_passes(g, nis, dof):
    """``HealthMonitor.gate`` of one run: the NIS is not above the gate of its dof."""
    return not (nis > g[int(g[G_OFF_GATE]) + dof])


@njit
def health_step(g, df, di, pos, nis, dof, accepted, n_missing, phi, rel_max, dt, hfo, hio, hbo, t, b, e, logdet):
    """Account one step of one run in place (``df``: dynamic floats from ``qp``, ``di``: dynamic ints) and
    write its :class:`~estimators.core.health.Health` fields into ``hfo[t, :, b]``, ``hio[t, :, b]``, ``hbo[t, :, b]``
    (``(T, 9 | 5 | 6, B)``, by index: see :func:`estimators.kernels.common.step_inputs`); ``hfo[t, 5, b]`` (the
    ESS) is NaN.

    ``rel_max``: the largest relative parameter std (for the switch-off); ``dt``: the step (the run time is
    kept in ``df``). ``pos``: the window slot of this step. ``e (nz,)``, ``logdet``: the whitened innovation of the
    channels used and the log-determinant of their covariance (:func:`estimators.kernels.innovations.whiten`).
    """
    k = int(g[G_K])
    W = int(g[G_W])
    nz = int(g[G_NZ])
    o = k                                    # start of the scalars after qp
    # the decaying random walk and the run time (base.Estimator.step), then HealthMonitor.update
    df[o + DF_TRUN] = df[o + DF_TRUN] + dt
    t_run = df[o + DF_TRUN]
    used = accepted and dof > 0
    dof_used = dof if used else 0
    if used:
        nis_used = nis
        if math.isnan(nis_used) or nis_used == math.inf:
            nis_used = 0.0
        elif nis_used == -math.inf:
            nis_used = -1.7976931348623157e308
    else:
        nis_used = 0.0
    bufo = o + 4 + 2 * k
    df[o + DF_NISSUM] = df[o + DF_NISSUM] - df[bufo + pos] + nis_used
    di[DI_DOFSUM] = di[DI_DOFSUM] - di[DI_LEN + pos] + dof_used
    df[bufo + pos] = nis_used
    di[DI_LEN + pos] = dof_used
    # the log-likelihood and the whiteness window (estimators.core.innovations.step_terms, HealthMonitor._white_step)
    if used:
        q = 0.0
        for c in range(nz):
            q += e[c] * e[c]
        df[bufo + W] = df[bufo + W] + (-0.5 * (q + logdet + dof_used * LOG_2PI))
    lags = int(g[G_WLAGS])
    Ww = int(g[G_WW])
    white_full = white_step(df, bufo + W + 1, Ww, nz, lags, e, used)
    di[DI_FILLED] = min(di[DI_FILLED] + 1, W)
    full = di[DI_FILLED] >= W
    dsum = min(di[DI_DOFSUM], W * nz)
    mean = df[o + DF_NISSUM] / max(dsum, 1) if dsum > 0 else math.nan
    low = g[int(g[G_OFF_LOW]) + dsum]
    high = g[int(g[G_OFF_HIGH]) + dsum]
    judge = full and dsum > 0
    over = judge and mean > high
    under = judge and mean < low
    white = white_q(df, bufo + W + 1, Ww, nz, lags)
    correlated = white_full and white > g[G_WHIGH]
    di[DI_OVER] = di[DI_OVER] + 1 if over else 0
    rejected_now = dof > 0 and not accepted
    if rejected_now:
        di[DI_REJRUN] = di[DI_REJRUN] + 1
    elif used:
        di[DI_REJRUN] = 0
    code = di[DI_DIV]
    if di[DI_OVER] > int(g[G_DIVW]) * W:
        code |= INCONSISTENT
    p0 = o + 4
    for j in range(k):
        if abs(phi[j] - df[p0 + j]) > df[p0 + k + j]:
            code |= IMPLAUSIBLE
            break
    if di[DI_REJRUN] > int(g[G_MAXREJ]):
        code |= LOST
    di[DI_DIV] = code
    di[DI_MISSING] = di[DI_MISSING] + n_missing
    di[DI_REJECTED] = di[DI_REJECTED] + (1 if rejected_now else 0)
    if g[G_SWON] != 0.0:
        below = rel_max < g[G_SWREL] and di[DI_PON] != 0
        if below:
            if math.isnan(df[o + DF_BELOW]):
                df[o + DF_BELOW] = t_run
        else:
            df[o + DF_BELOW] = math.nan
        hit = below and (t_run - df[o + DF_BELOW] >= g[G_SWHOLD] - 1e-12)
        if hit:
            df[o + DF_SWT] = t_run
            di[DI_PON] = 0
    hfo[t, 0, b] = nis
    hfo[t, 1, b] = mean
    hfo[t, 2, b] = low
    hfo[t, 3, b] = high
    hfo[t, 4, b] = df[o + DF_SWT]
    hfo[t, 5, b] = math.nan
    hfo[t, 6, b] = white if white_full else math.nan
    hfo[t, 7, b] = g[G_WHIGH]
    hfo[t, 8, b] = df[bufo + W]
    hio[t, 0, b] = dof_used
    hio[t, 1, b] = code
    hio[t, 2, b] = di[DI_REPAIRS]
    hio[t, 3, b] = di[DI_MISSING]
    hio[t, 4, b] = di[DI_REJECTED]
    hbo[t, 0, b] = over or under
    hbo[t, 1, b] = over
    hbo[t, 2, b] = under
    hbo[t, 3, b] = code != 0
    hbo[t, 4, b] = di[DI_PON] != 0
    hbo[t, 5, b] = correlated
