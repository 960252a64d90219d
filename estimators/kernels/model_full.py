"""The four-wheel model of the full parameter layout for the per-run kernels: the RK4 step and the sensors of one
run's points, each point with its own parameters *and its own input*.

The full layout (:data:`vehicle_env.models.four_wheel.PARAM_ORDER_FULL`: ``[lf, lr, m, Cx, Cy, CA, J, mu, b_r,
b_ay, b_delta]``) with either tyre law of :mod:`vehicle_env.models.four_wheel` (:data:`LINEAR`, the linear one:
``mu`` has no effect) or :mod:`vehicle_env.models.magic_formula` (:data:`MAGIC_FORMULA`): the steering that acts
is ``u[4] - b_delta`` per point (``b_delta`` may be estimated), the gyro reads ``r + b_r``, the imu's accelerometer
``ay + b_ay``. A classic theta (7 columns) is accepted as well (linear tyres, no offsets): the joint filters' latent
input (:mod:`estimators.filters.joint.latent`) gives every sigma point its own input in either layout.

Laid out as :func:`estimators.kernels.model.fw_step_points`: the points of one run side by side (one row of the
scratch array per quantity), the four RK4 stages one after the other over all points through one call site of the
forces, in the reference's order of operations. The per-point terms and the forces are those of
:mod:`estimators.kernels.soa_model` (the same tuples: :func:`~estimators.kernels.soa_model.fw_load` /
:func:`~estimators.kernels.soa_model.mf_load` read them back from the rows of the scratch array; here a "run" of
those functions is a point). ``tests/test_compiled_full.py`` checks these functions against the numpy models.

Only the full-layout kernels (:mod:`estimators.filters.joint.kernel_full`) import this module: the classic kernels
do not compile it.
"""

from __future__ import annotations

import math

import numpy as np

from ._nb import njit, select
from .elementary import atan2
from .layout import LINEAR, MAGIC_FORMULA, tyre_id  # noqa: F401  (the tyre laws' numbers, here for the kernels' readers)
from .linalg import copy1, copy2, mm
from .model import IMU, _stage
from .soa_math import sin_cos
from .soa_model import (GRAVITY, I_BAY, I_BDELTA, I_BR, I_MU, MF_C_LAT, MF_C_LON, MF_E_LON, fw_forces, fw_load,
                        magic_formula, mf_forces, mf_load)

#: rows of the scratch array ``wk (POINT_ROWS, S)``: the per-point terms (at most 14), the state, the last stage's
#: derivative and the weighted sum of the stages' (3 each)
POINT_ROWS = 23
#: width of the full theta
N_FULL = 11


@njit(inline="always")
def lin_terms(TH, U, i):
    """:func:`vehicle_env.models.four_wheel.step_terms` of point ``i`` (``TH (S, 7 | 11)``, ``U (S, 5)``): the 11 terms of
    :func:`estimators.kernels.soa_model.fw_terms` with the steering that acts, ``u[4] - b_delta`` (full layout)."""
    lf, lr, m, Cx, Cy, CA, J = TH[i, 0], TH[i, 1], TH[i, 2], TH[i, 3], TH[i, 4], TH[i, 5], TH[i, 6]
    delta = U[i, 4] - TH[i, I_BDELTA] if TH.shape[1] == N_FULL else U[i, 4]
    J = select(math.isnan(J), ((lf + lr) / 2.0) ** 2 * m, J + 0.0 * m)
    s, co = sin_cos(delta)
    sF = U[i, 0] + U[i, 1]
    sR = U[i, 2] + U[i, 3]
    FxF = Cx * sF
    Cy2 = 2.0 * Cy
    return (delta, lf, lr, CA, Cy2, FxF * co + Cx * sR, FxF * s, Cy2 * co, Cy2 * s, 1.0 / m, 1.0 / J)


@njit(inline="always")
def mf_terms(TH, U, i):
    """:func:`vehicle_env.models.magic_formula.car_terms` of point ``i`` (full ``TH (S, 11)``): the 14 terms of
    :func:`estimators.kernels.soa_model.mf_terms`."""
    lf, lr, m, Cx, Cy, CA, J, mu = (TH[i, 0], TH[i, 1], TH[i, 2], TH[i, 3], TH[i, 4], TH[i, 5], TH[i, 6],
                                    TH[i, I_MU])
    delta = U[i, 4] - TH[i, I_BDELTA]
    s, co = sin_cos(delta)
    w = 0.5 * m * GRAVITY / (lf + lr)
    Df, Dr = mu * (w * lr), mu * (w * lf)
    FxF = magic_formula(U[i, 0], Cx, Df, MF_C_LON, MF_E_LON) + magic_formula(U[i, 1], Cx, Df, MF_C_LON, MF_E_LON)
    FxR = magic_formula(U[i, 2], Cx, Dr, MF_C_LON, MF_E_LON) + magic_formula(U[i, 3], Cx, Dr, MF_C_LON, MF_E_LON)
    J = select(math.isnan(J), ((lf + lr) / 2.0) ** 2 * m, J)
    return (delta, co, s, lf, lr, Cy / (MF_C_LAT * Df), Cy / (MF_C_LAT * Dr), CA, Df, Dr, FxF, FxR, 1.0 / m, 1.0 / J)


@njit(inline="always")
def _points(terms, load, forces, X, U, TH, mc, OUT, wk):
    """RK4 steps of the points ``X (S, >= 3)`` (inputs ``U (S, 5)``, parameters ``TH (S, ntheta)``) into the first three
    columns of ``OUT`` with the tyre law ``terms`` / ``load`` / ``forces``."""
    S = X.shape[0]
    h = mc[2] / mc[3]
    for i in range(S):
        k = terms(TH, U, i)
        for j in range(len(k)):
            wk[j, i] = k[j]
        wk[14, i], wk[15, i], wk[16, i] = X[i, 0], X[i, 1], X[i, 2]
    for _ in range(int(mc[3])):
        for st in range(4):
            first = st == 0
            cs = h if st == 3 else 0.5 * h
            w = 1.0 if first or st == 3 else 2.0
            for i in range(S):
                k = load(wk, i)
                vx, vy, r = wk[14, i], wk[15, i], wk[16, i]
                _, ka, kb, kc = forces(select(first, vx, vx + cs * wk[17, i]), select(first, vy, vy + cs * wk[18, i]),
                                       select(first, r, r + cs * wk[19, i]), k)
                wk[17, i], wk[18, i], wk[19, i] = ka, kb, kc
                wk[20, i] = select(first, ka, wk[20, i] + w * ka)
                wk[21, i] = select(first, kb, wk[21, i] + w * kb)
                wk[22, i] = select(first, kc, wk[22, i] + w * kc)
        for i in range(S):
            wk[14, i] = wk[14, i] + (h / 6.0) * wk[20, i]
            wk[15, i] = wk[15, i] + (h / 6.0) * wk[21, i]
            wk[16, i] = wk[16, i] + (h / 6.0) * wk[22, i]
    for i in range(S):
        OUT[i, 0], OUT[i, 1], OUT[i, 2] = wk[14, i], wk[15, i], wk[16, i]


@njit
def step_points(X, U, TH, tyre, mc, OUT, wk):
    """One RK4 step of each point ``X[i, :3]`` with its input ``U[i]`` and parameters ``TH[i]`` into ``OUT[i, :3]``
    (``tyre``: :data:`LINEAR` or :data:`MAGIC_FORMULA`; ``wk (POINT_ROWS, S)`` scratch)."""
    if tyre == MAGIC_FORMULA:
        _points(mf_terms, mf_load, mf_forces, X, U, TH, mc, OUT, wk)
    else:
        _points(lin_terms, fw_load, fw_forces, X, U, TH, mc, OUT, wk)


@njit
def measure_points(X, U, TH, tyre, mc, Z):
    """The sensor of each point ``X[i, :3]`` (input ``U[i]``, parameters ``TH[i]``) into ``Z[i]``:
    :func:`vehicle_env.models.body.sensor_output`, ``[vx, vy, r + b_r]`` (full-state) or ``[vx, ay + b_ay, r + b_r]``
    (imu; ``ay = Y / m`` with Magic-Formula tyres, ``Y * (1 / m)`` with linear ones, as the reference); a classic
    theta has no offsets."""
    full = TH.shape[1] == N_FULL
    imu = int(mc[1]) == IMU
    for i in range(Z.shape[0]):
        Z[i, 0] = X[i, 0]
        Z[i, 2] = X[i, 2] + TH[i, I_BR] if full else X[i, 2]
        if not imu:
            Z[i, 1] = X[i, 1]
        elif tyre == MAGIC_FORMULA:
            k = mf_terms(TH, U, i)
            Z[i, 1] = mf_forces(X[i, 0], X[i, 1], X[i, 2], k)[0] / TH[i, 2] + TH[i, I_BAY]
        else:
            k = lin_terms(TH, U, i)
            ay = fw_forces(X[i, 0], X[i, 1], X[i, 2], k)[0] * k[9]
            Z[i, 1] = ay + TH[i, I_BAY] if full else ay


# --------------------------------------------------------------------------- exact Jacobians (the joint EKF)
#: columns of the forward-mode directions of :func:`ode_jac`: the state (3), the full theta (11), the input (5)
NQ = 3 + N_FULL + 5


@njit(inline="always")
def _ind(c):
    """1.0 where ``c``, else 0.0 (a seed of the forward mode)."""
    return select(c, 1.0, 0.0)


@njit(inline="always")
def _mf_partials(x, B, peak, C):
    """``(F, dF/dx, dF/dK, dF/dD)`` of the Magic Formula with ``E = 0`` (:func:`vehicle_env.models.magic_formula.
    magic_formula_partials`), ``B = K / (C D)`` given."""
    w = B * x
    ang = C * atan2(w, 1.0)
    sa, ca = sin_cos(ang)
    dw = peak * ca * C / (1.0 + w * w)
    return peak * sa, B * dw, x / (C * peak) * dw, sa - w / peak * dw


@njit
def ode_jac(x, u, th, tyre, f, A, Bt, Bu):
    """The continuous dynamics of one sample and its exact Jacobians: ``f (3,)``, ``A = df/dx (3, 3)``, ``Bt =
    df/dtheta (3, ntheta)`` (``ntheta`` 7 or 11), ``Bu = df/du (3, 5)``: :func:`vehicle_env.models.four_wheel.ode_jac`
    (``input_jac=True``) of either tyre law. Forward mode as :func:`vehicle_env.models.magic_formula.ode_jac`: the
    values once, then each of the :data:`NQ` directions ``[x | theta (full) | u]`` through the same equations (the
    ``J`` column is ``d/dJ`` where ``J`` is given and zero where it is derived; the linear law's ``mu`` column 0)."""
    nth = th.shape[0]
    full = nth == N_FULL
    vx, vy, r = x[0], x[1], x[2]
    lf, lr, m, Cx, Cy, CA, Jp = th[0], th[1], th[2], th[3], th[4], th[5], th[6]
    mu = th[I_MU] if full else 1.0
    delta = u[4] - th[I_BDELTA] if full else u[4]
    s, c = sin_cos(delta)
    nf, nr = vy + lf * r, vy - lr * r
    qf, qr = 1.0 / (nf * nf + vx * vx), 1.0 / (nr * nr + vx * vx)
    aF = delta - atan2(nf, vx)
    aR = -atan2(nr, vx)
    L = lf + lr
    w = 0.5 * m * GRAVITY / L
    zf, zr = w * lr, w * lf
    Df, Dr = mu * zf, mu * zr
    mf = tyre == MAGIC_FORMULA
    sF, sR = u[0] + u[1], u[2] + u[3]
    if mf:
        FyF1, FaF, FKF, FDF = _mf_partials(aF, Cy / (MF_C_LAT * Df), Df, MF_C_LAT)
        FyR1, FaR, FKR, FDR = _mf_partials(aR, Cy / (MF_C_LAT * Dr), Dr, MF_C_LAT)
        FyF, FyR = 2.0 * FyF1, 2.0 * FyR1
        l0, s0, k0, d0 = _mf_partials(u[0], Cx / (MF_C_LON * Df), Df, MF_C_LON)
        l1, s1, k1, d1 = _mf_partials(u[1], Cx / (MF_C_LON * Df), Df, MF_C_LON)
        l2, s2, k2, d2 = _mf_partials(u[2], Cx / (MF_C_LON * Dr), Dr, MF_C_LON)
        l3, s3, k3, d3 = _mf_partials(u[3], Cx / (MF_C_LON * Dr), Dr, MF_C_LON)
        FxF, FxR = l0 + l1, l2 + l3
    else:
        FaF = FKF = FDF = FaR = FKR = FDR = 0.0
        s0 = s1 = s2 = s3 = k0 = k1 = k2 = k3 = d0 = d1 = d2 = d3 = 0.0
        FyF, FyR = 2.0 * Cy * aF, 2.0 * Cy * aR
        FxF, FxR = Cx * sF, Cx * sR
    lat_f = FxF * s + FyF * c
    X = FxF * c - FyF * s + FxR - CA * vx * vx
    Y = lat_f + FyR
    N = lf * lat_f - lr * FyR
    derived = math.isnan(Jp)
    half = 0.5 * L
    Jv = half * half * m if derived else Jp
    inv_m = 1.0 / m
    f[0], f[1], f[2] = vy * r + X * inv_m, Y * inv_m - vx * r, N / Jv
    for q in range(NQ):
        e = q - 3                       # the theta column
        dvx, dvy, dr = _ind(q == 0), _ind(q == 1), _ind(q == 2)
        dlf, dlr, dm, dCx, dCy = _ind(e == 0), _ind(e == 1), _ind(e == 2), _ind(e == 3), _ind(e == 4)
        dCA, dJ, dmu = _ind(e == 5), _ind(e == 6), _ind(e == I_MU)
        ds0, ds1, ds2, ds3 = _ind(q == 14), _ind(q == 15), _ind(q == 16), _ind(q == 17)
        ddelta = _ind(q == 18) - (_ind(e == I_BDELTA) if full else 0.0)
        dc, ds = -s * ddelta, c * ddelta
        daF = ddelta - qf * (vx * (dvy + r * dlf + lf * dr) - nf * dvx)
        daR = -qr * (vx * (dvy - r * dlr - lr * dr) - nr * dvx)
        if mf:
            dw = (0.5 * GRAVITY / L) * dm - (w / L) * (dlf + dlr)
            dDf = zf * dmu + mu * (lr * dw + w * dlr)
            dDr = zr * dmu + mu * (lf * dw + w * dlf)
            dFyF = 2.0 * (FaF * daF + FKF * dCy + FDF * dDf)
            dFyR = 2.0 * (FaR * daR + FKR * dCy + FDR * dDr)
            dFxF = s0 * ds0 + k0 * dCx + d0 * dDf + (s1 * ds1 + k1 * dCx + d1 * dDf)
            dFxR = s2 * ds2 + k2 * dCx + d2 * dDr + (s3 * ds3 + k3 * dCx + d3 * dDr)
        else:
            dFyF = 2.0 * (aF * dCy + Cy * daF)
            dFyR = 2.0 * (aR * dCy + Cy * daR)
            dFxF = sF * dCx + Cx * (ds0 + ds1)
            dFxR = sR * dCx + Cx * (ds2 + ds3)
        dlat = dFxF * s + FxF * ds + dFyF * c + FyF * dc
        dX = dFxF * c + FxF * dc - dFyF * s - FyF * ds + dFxR - vx * vx * dCA - 2.0 * CA * vx * dvx
        dY = dlat + dFyR
        dN = lat_f * dlf + lf * dlat - FyR * dlr - lr * dFyR
        dJv = half * m * (dlf + dlr) + half * half * dm if derived else dJ
        g0 = r * dvy + vy * dr + inv_m * dX - X * inv_m * inv_m * dm
        g1 = inv_m * dY - Y * inv_m * inv_m * dm - r * dvx - vx * dr
        g2 = dN / Jv - N / (Jv * Jv) * dJv
        if q < 3:
            A[0, q], A[1, q], A[2, q] = g0, g1, g2
        elif q >= 14:
            Bu[0, q - 14], Bu[1, q - 14], Bu[2, q - 14] = g0, g1, g2
        elif e < nth:
            Bt[0, e], Bt[1, e], Bt[2, e] = g0, g1, g2


@njit
def jac_work(nth):
    """Work arrays of :func:`step_jac` for a theta of ``nth`` columns (the parameters and the input: ``nth + 5``)."""
    npar = nth + 5
    return (np.empty(3), np.empty(3), np.empty((4, 3)), np.empty((4, 3, 3)), np.empty((4, 3, npar)),
            np.empty((4, 3, 3)), np.empty((4, 3, npar)), np.empty((3, 3)), np.empty((3, npar)), np.empty((3, 3)),
            np.empty((3, npar)), np.empty((3, npar)), np.empty((3, nth)), np.empty((3, 5)))


@njit
def step_jac(x, u, th, tyre, mc, xo, F, G, Gu, jw):
    """RK4 step of one sample with its exact Jacobians (:func:`vehicle_env.models.integrate.rk4_step_jac` of
    :func:`ode_jac`): ``xo (3,)``, ``F (3, 3)``, ``G = dx'/dtheta (3, ntheta)``, ``Gu = dx'/du (3, 5)`` (the input held
    over the step; the chain rule over ``[theta, u]`` together, as :func:`vehicle_env.models.four_wheel.step_jac`
    with ``input_jac``); ``jw``: :func:`jac_work`. The arithmetic of :func:`estimators.kernels.model.step_jac_into`."""
    nth = th.shape[0]
    npar = nth + 5
    h = mc[2] / mc[3]
    xc, xs, kk, A, Bs, dx, dp, tmp, tmpp, Fs, Gs, GG, Bt, Bu = jw
    copy1(xc, x)
    cs = (0.0, 0.5 * h, 0.5 * h, h)
    for step_i in range(int(mc[3])):
        for st in range(4):
            cc = cs[st]
            for i in range(3):
                xs[i] = xc[i] if st == 0 else xc[i] + cc * kk[st - 1, i]
            ode_jac(xs, u, th, tyre, kk[st], A[st], Bt, Bu)
            for i in range(3):
                for j in range(nth):
                    Bs[st, i, j] = Bt[i, j]
                for j in range(5):
                    Bs[st, i, nth + j] = Bu[i, j]
            if st == 0:
                copy2(dx[0], A[0])
                copy2(dp[0], Bs[0])
            else:
                _stage(A[st], dx[st - 1], dp[st - 1], Bs[st], cc, dx[st], dp[st], tmp, tmpp)
        for i in range(3):
            xc[i] = xc[i] + (h / 6.0) * (kk[0, i] + 2.0 * kk[1, i] + 2.0 * kk[2, i] + kk[3, i])
        for i in range(3):
            for j in range(3):
                Fs[i, j] = (1.0 if i == j else 0.0) + (h / 6.0) * (dx[0, i, j] + 2.0 * dx[1, i, j] + 2.0 * dx[2, i, j]
                                                                   + dx[3, i, j])
            for j in range(npar):
                Gs[i, j] = (h / 6.0) * (dp[0, i, j] + 2.0 * dp[1, i, j] + 2.0 * dp[2, i, j] + dp[3, i, j])
        if step_i == 0:
            copy2(F, Fs)
            copy2(GG, Gs)
        else:
            mm(Fs, GG, tmpp)
            for i in range(3):
                for j in range(npar):
                    GG[i, j] = tmpp[i, j] + Gs[i, j]
            mm(Fs, F, tmp)
            copy2(F, tmp)
    copy1(xo, xc)
    for i in range(3):
        for j in range(nth):
            G[i, j] = GG[i, j]
        for j in range(5):
            Gu[i, j] = GG[i, nth + j]


@njit
def measure_jac(x, u, th, tyre, mc, z, Hx, Ht, Hu, f, A, Bt, Bu):
    """The sensor of one sample with its exact Jacobians (:func:`vehicle_env.models.four_wheel.measure_jac`,
    ``input_jac=True``): ``z (3,)``, ``Hx (3, 3)``, ``Ht (3, ntheta)``, ``Hu (3, 5)``; ``f, A, Bt, Bu`` work arrays of
    :func:`ode_jac` (the imu's ``ay = vy_dot + vx r``)."""
    full = th.shape[0] == N_FULL
    Hx[:, :] = 0.0
    Ht[:, :] = 0.0
    Hu[:, :] = 0.0
    for i in range(3):
        Hx[i, i] = 1.0
    vx, vy, r = x[0], x[1], x[2]
    z[0] = vx
    z[2] = r + th[I_BR] if full else r
    if full:
        Ht[2, I_BR] = 1.0
    if int(mc[1]) == IMU:
        ode_jac(x, u, th, tyre, f, A, Bt, Bu)
        ay = f[1] + vx * r
        z[1] = ay + th[I_BAY] if full else ay
        Hx[1, 0] = A[1, 0] + r
        Hx[1, 1] = A[1, 1]
        Hx[1, 2] = A[1, 2] + vx
        for j in range(Ht.shape[1]):
            Ht[1, j] = Bt[1, j]
        if full:
            Ht[1, I_BAY] += 1.0
        for j in range(5):
            Hu[1, j] = Bu[1, j]
    else:
        z[1] = vy
