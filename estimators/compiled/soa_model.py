"""The vehicle models' RK4 step and sensors across runs, for the structure-of-arrays kernels.

The per-run kernels (:mod:`estimators.compiled.model`) lay one run's sigma points side by side; here the runs of
a chunk are side by side in the innermost loop (arrays ``(..., C)``, run ``c`` last), so that LLVM vectorises
the slip angles' ``atan2``, the divisions, ``exp`` and ``sin``/``cos`` across runs (:mod:`.soa_math`). The
arithmetic is that of :mod:`estimators.compiled.model` (and so of :mod:`vehicle_env.models`) in the same order of
operations; ``tests/test_soa.py`` checks it against the numpy models.

Arrays (``C`` the chunk's capacity, ``nc <= C`` the runs in it):

* points ``X (S, ncol, C)``: point ``i``'s state components in columns ``x0 .. x0 + nx - 1``;
* parameters ``TH (S, ntheta, C)`` (full theta of each point of each run);
* inputs ``U (nu, C)``; ``US (4, C)`` per-run terms of the input (four-wheel: ``cos delta, sin delta``;
  kinematic: ``tan delta``), :func:`input_terms`;
* scratch ``wk (POINT_ROWS, C)``.

The tyre law is a separate inlined function (:func:`linear_axles`: the axles' lateral forces from the slip
angles); a Magic-Formula law replaces it and its terms (:func:`fw_terms`) without touching the integrator.
"""

from __future__ import annotations

import math

from ._nb import njit, select
from .elementary import atan2
from .model import FOUR_WHEEL, IMU
from .soa_math import sin_cos

#: rows of the scratch array of :func:`step_points`: the 11 per-point terms, the state (4), the last stage's
#: derivative (4), the weighted sum of the stages' (4), the kinematic model's per-point beta terms (2)
POINT_ROWS = 25


@njit(inline="always")
def input_terms(mc, U, US, nc):
    """Per-run terms of the input (constant over the step and the points): four-wheel ``cos``, ``sin`` of the
    steering ``U[4]`` into ``US[0], US[1]``; kinematic ``tan`` of the steering ``U[0]`` into ``US[0]``
    (``np.tan``: a library call per run, not per point)."""
    if int(mc[0]) == FOUR_WHEEL:
        for c in range(nc):
            s, co = sin_cos(U[4, c])
            US[0, c] = co
            US[1, c] = s
    else:
        for c in range(nc):
            US[0, c] = math.tan(U[0, c])


# --------------------------------------------------------------------------- four-wheel
@njit(inline="always")
def fw_terms(TH, i, U, US, mc, c):
    """:func:`estimators.compiled.model.fw_terms_row` of point ``i`` of run ``c`` (linear tyres)."""
    lf, lr, m, Cx, Cy = TH[i, 0, c], TH[i, 1, c], TH[i, 2, c], TH[i, 3, c], TH[i, 4, c]
    if TH.shape[1] >= 7:
        CA, J = TH[i, 5, c], TH[i, 6, c]
    else:
        CA, J = mc[4], mc[5]
    J = select(math.isnan(J), ((lf + lr) / 2.0) ** 2 * m, J + 0.0 * m)
    co, s = US[0, c], US[1, c]
    sF = U[0, c] + U[1, c]
    sR = U[2, c] + U[3, c]
    FxF = Cx * sF
    Cy2 = 2.0 * Cy
    return (U[4, c], lf, lr, CA, Cy2, FxF * co + Cx * sR, FxF * s, Cy2 * co, Cy2 * s, 1.0 / m, 1.0 / J)


@njit(inline="always")
def linear_axles(aF, aR, k):
    """The linear tyre law: ``(F_yF cos delta, F_yF sin delta, F_yR)`` of the slip angles (``F_y = 2 Cy alpha`` per
    axle), in :func:`estimators.compiled.model.fw_forces`' order of operations."""
    return k[7] * aF, k[8] * aF, k[4] * aR


@njit(inline="always")
def fw_forces(vx, vy, r, k):
    """:func:`estimators.compiled.model.fw_forces` with the tyre law :func:`linear_axles`."""
    delta, lf, lr, CA = k[0], k[1], k[2], k[3]
    aF = delta - atan2(vy + lf * r, vx)
    aR = -atan2(vy - lr * r, vx)
    yc, ys, FyR = linear_axles(aF, aR, k)
    lat_f = k[6] + yc
    X = k[5] - ys - CA * vx * vx
    Y = lat_f + FyR
    N = lf * lat_f - lr * FyR
    return Y, vy * r + X * k[9], Y * k[9] - vx * r, N * k[10]


@njit(inline="always")
def _fw_points(X, x0, TH, U, US, mc, OUT, o0, S, nc, wk):
    h = mc[2] / mc[3]
    nsub = int(mc[3])
    for i in range(S):
        for c in range(nc):
            k = fw_terms(TH, i, U, US, mc, c)
            for j in range(11):
                wk[j, c] = k[j]
            wk[11, c], wk[12, c], wk[13, c] = X[i, x0, c], X[i, x0 + 1, c], X[i, x0 + 2, c]
        for _ in range(nsub):
            for st in range(4):
                first = st == 0
                cs = h if st == 3 else 0.5 * h
                w = 1.0 if first or st == 3 else 2.0
                for c in range(nc):
                    k = (wk[0, c], wk[1, c], wk[2, c], wk[3, c], wk[4, c], wk[5, c], wk[6, c], wk[7, c], wk[8, c],
                         wk[9, c], wk[10, c])
                    vx, vy, r = wk[11, c], wk[12, c], wk[13, c]
                    _, ka, kb, kc = fw_forces(select(first, vx, vx + cs * wk[15, c]),
                                              select(first, vy, vy + cs * wk[16, c]),
                                              select(first, r, r + cs * wk[17, c]), k)
                    wk[15, c], wk[16, c], wk[17, c] = ka, kb, kc
                    wk[19, c] = select(first, ka, wk[19, c] + w * ka)
                    wk[20, c] = select(first, kb, wk[20, c] + w * kb)
                    wk[21, c] = select(first, kc, wk[21, c] + w * kc)
            for c in range(nc):
                wk[11, c] = wk[11, c] + (h / 6.0) * wk[19, c]
                wk[12, c] = wk[12, c] + (h / 6.0) * wk[20, c]
                wk[13, c] = wk[13, c] + (h / 6.0) * wk[21, c]
        for c in range(nc):
            OUT[i, o0, c], OUT[i, o0 + 1, c], OUT[i, o0 + 2, c] = wk[11, c], wk[12, c], wk[13, c]


# --------------------------------------------------------------------------- kinematic
@njit(inline="always")
def _kin_points(X, x0, TH, U, US, mc, OUT, o0, S, nc, wk):
    """:func:`estimators.compiled.model.kin_step` across runs; ``beta`` and ``sin beta`` depend on the parameters and
    the steering only, so they are computed once per point (the same numbers as per stage)."""
    h = mc[2] / mc[3]
    nsub = int(mc[3])
    for i in range(S):
        for c in range(nc):
            lf, lr = TH[i, 0, c], TH[i, 1, c]
            beta = atan2(lr / (lf + lr) * US[0, c], 1.0)
            wk[0, c] = beta
            wk[1, c] = sin_cos(beta)[0]
            wk[2, c] = lr
            wk[11, c], wk[12, c] = X[i, x0, c], X[i, x0 + 1, c]
            wk[13, c], wk[14, c] = X[i, x0 + 2, c], X[i, x0 + 3, c]
        for _ in range(nsub):
            for st in range(4):
                first = st == 0
                cs = h if st == 3 else 0.5 * h
                w = 1.0 if first or st == 3 else 2.0
                for c in range(nc):
                    psi = select(first, wk[13, c], wk[13, c] + cs * wk[17, c])
                    v = select(first, wk[14, c], wk[14, c] + cs * wk[18, c])
                    sh, ch = sin_cos(psi + wk[0, c])
                    ka, kb, kc, kd = v * ch, v * sh, v / wk[2, c] * wk[1, c], U[1, c]
                    wk[15, c], wk[16, c], wk[17, c], wk[18, c] = ka, kb, kc, kd
                    wk[19, c] = select(first, ka, wk[19, c] + w * ka)
                    wk[20, c] = select(first, kb, wk[20, c] + w * kb)
                    wk[21, c] = select(first, kc, wk[21, c] + w * kc)
                    wk[22, c] = select(first, kd, wk[22, c] + w * kd)
            for c in range(nc):
                wk[11, c] = wk[11, c] + (h / 6.0) * wk[19, c]
                wk[12, c] = wk[12, c] + (h / 6.0) * wk[20, c]
                wk[13, c] = wk[13, c] + (h / 6.0) * wk[21, c]
                wk[14, c] = wk[14, c] + (h / 6.0) * wk[22, c]
        for c in range(nc):
            OUT[i, o0, c], OUT[i, o0 + 1, c] = wk[11, c], wk[12, c]
            OUT[i, o0 + 2, c], OUT[i, o0 + 3, c] = wk[13, c], wk[14, c]


# --------------------------------------------------------------------------- generic
@njit
def step_points(X, x0, TH, U, US, mc, OUT, o0, S, nc, wk):
    """RK4 steps of the points ``X[:S, x0:x0 + nx, :nc]`` with their parameters ``TH`` into ``OUT[:S, o0:o0 + nx,
    :nc]`` (``US``: :func:`input_terms` of this step; ``wk (POINT_ROWS, C)`` scratch)."""
    if int(mc[0]) == FOUR_WHEEL:
        _fw_points(X, x0, TH, U, US, mc, OUT, o0, S, nc, wk)
    else:
        _kin_points(X, x0, TH, U, US, mc, OUT, o0, S, nc, wk)


@njit
def measure_points(X, x0, r0, TH, U, US, mc, Z, S, nc):
    """The sensor of the points ``X[r0 + i, x0:x0 + nx]`` (their parameters ``TH[r0 + i]``, read only by the imu
    sensor) into ``Z[i, :, :nc]``, ``i < S``."""
    if int(mc[0]) == FOUR_WHEEL and int(mc[1]) == IMU:
        for i in range(S):
            r = r0 + i
            for c in range(nc):
                k = fw_terms(TH, r, U, US, mc, c)
                Z[i, 0, c], Z[i, 2, c] = X[r, x0, c], X[r, x0 + 2, c]
                Z[i, 1, c] = fw_forces(X[r, x0, c], X[r, x0 + 1, c], X[r, x0 + 2, c], k)[0] * k[9]
    else:
        nz = Z.shape[1]
        for i in range(S):
            for j in range(nz):
                for c in range(nc):
                    Z[i, j, c] = X[r0 + i, x0 + j, c]
