"""The vehicle models' RK4 step and sensors across runs, for the structure-of-arrays kernels.

The per-run kernels (:mod:`estimators.kernels.model`) lay one run's sigma points side by side; here the runs of
a chunk are side by side in the innermost loop (arrays ``(..., C)``, run ``c`` last), so that LLVM vectorises
the slip angles' ``atan2``, the divisions, ``exp`` and ``sin``/``cos`` across runs (:mod:`.soa_math`). The
arithmetic is that of :mod:`estimators.kernels.model` (and so of :mod:`vehicle_env.models`) in the same order of
operations; ``tests/test_soa.py`` checks it against the numpy models.

Arrays (``C`` the chunk's capacity, ``nc <= C`` the runs in it):

* points ``X (S, ncol, C)``: point ``i``'s state components in columns ``x0 .. x0 + nx - 1``;
* parameters ``TH (S, ntheta, C)`` (full theta of each point of each run);
* inputs ``U (nu, C)``; ``US (4, C)`` per-run terms of the input (four-wheel: ``cos delta, sin delta``;
  kinematic: ``tan delta``), :func:`input_terms`;
* scratch ``wk (POINT_ROWS, C)``.

The tyre law is a separate inlined function: the integrator (:func:`_fw_points`) takes the per-point terms and the
forces as functions, the linear law's (:func:`fw_terms`, :func:`linear_axles` in :func:`fw_forces`) or the
Magic-Formula law's (:func:`mf_terms`, :func:`mf_axles` in :func:`mf_forces`: full parameter layout, friction
``mu``, the steering offset ``b_delta``; :func:`mf_step_points`, :func:`mf_measure_points` with the sensor offsets
``b_r``, ``b_ay``). The filter kernels call :func:`step_points` (linear tyres, classic layout) only: the
Magic-Formula step is not yet wired into them (its copy of the integrator would be compiled into every kernel).
"""

from __future__ import annotations

import math

from ._nb import njit, select
from .elementary import atan2
from .model import FOUR_WHEEL, IMU
from .soa_math import sin_cos

#: rows of the scratch array of :func:`step_points`: the per-point terms (at most 14), the state, the last stage's
#: derivative and the weighted sum of the stages' (3 each; the kinematic model's 4 each from row 11)
POINT_ROWS = 23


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
    """:func:`estimators.kernels.model.fw_terms_row` of point ``i`` of run ``c`` (linear tyres)."""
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
    axle), in :func:`estimators.kernels.model.fw_forces`' order of operations."""
    return k[7] * aF, k[8] * aF, k[4] * aR


@njit(inline="always")
def fw_forces(vx, vy, r, k):
    """:func:`estimators.kernels.model.fw_forces` with the tyre law :func:`linear_axles`."""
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
def fw_load(wk, c):
    """The 11 terms of :func:`fw_terms` from the rows ``0 .. 10`` of ``wk``."""
    return (wk[0, c], wk[1, c], wk[2, c], wk[3, c], wk[4, c], wk[5, c], wk[6, c], wk[7, c], wk[8, c], wk[9, c],
            wk[10, c])


@njit(inline="always")
def _fw_points(terms, load, forces, X, x0, TH, U, US, mc, OUT, o0, S, nc, wk):
    """RK4 over the points of every run with the tyre law ``terms`` (per point: a tuple of at most 14 floats, kept in
    the rows ``0 ..`` of ``wk`` and read back by ``load``) and ``forces`` (``(Y, vx_dot, vy_dot, r_dot)`` at a state);
    the stages one after the other over all points through one call site of ``forces``, in the reference's order of
    operations: stage ``s`` at ``x + c_s k_{s-1}``, then ``x + h / 6 (k_1 + 2 k_2 + 2 k_3 + k_4)``."""
    h = mc[2] / mc[3]
    nsub = int(mc[3])
    for i in range(S):
        for c in range(nc):
            k = terms(TH, i, U, US, mc, c)
            for j in range(len(k)):
                wk[j, c] = k[j]
            wk[14, c], wk[15, c], wk[16, c] = X[i, x0, c], X[i, x0 + 1, c], X[i, x0 + 2, c]
        for _ in range(nsub):
            for st in range(4):
                first = st == 0
                cs = h if st == 3 else 0.5 * h
                w = 1.0 if first or st == 3 else 2.0
                for c in range(nc):
                    k = load(wk, c)
                    vx, vy, r = wk[14, c], wk[15, c], wk[16, c]
                    _, ka, kb, kc = forces(select(first, vx, vx + cs * wk[17, c]),
                                           select(first, vy, vy + cs * wk[18, c]),
                                           select(first, r, r + cs * wk[19, c]), k)
                    wk[17, c], wk[18, c], wk[19, c] = ka, kb, kc
                    wk[20, c] = select(first, ka, wk[20, c] + w * ka)
                    wk[21, c] = select(first, kb, wk[21, c] + w * kb)
                    wk[22, c] = select(first, kc, wk[22, c] + w * kc)
            for c in range(nc):
                wk[14, c] = wk[14, c] + (h / 6.0) * wk[20, c]
                wk[15, c] = wk[15, c] + (h / 6.0) * wk[21, c]
                wk[16, c] = wk[16, c] + (h / 6.0) * wk[22, c]
        for c in range(nc):
            OUT[i, o0, c], OUT[i, o0 + 1, c], OUT[i, o0 + 2, c] = wk[14, c], wk[15, c], wk[16, c]


# --------------------------------------------------------------------------- Magic-Formula tyres (full layout)
#: :data:`vehicle_env.models.magic_formula.GRAVITY` and ``SHAPE`` (tested equal): the kernels compile from this
#: package's sources only
GRAVITY = 9.81
MF_C_LON, MF_E_LON, MF_C_LAT, MF_E_LAT = 1.65, 0.0, 1.3, 0.0
#: columns of the full theta (:data:`vehicle_env.params.FULL_PARAM_NAMES`)
I_MU, I_BR, I_BAY, I_BDELTA = 7, 8, 9, 10


@njit(inline="always")
def magic_formula(x, stiffness, peak, C, E):
    """:func:`vehicle_env.models.magic_formula.magic_formula` of floats, branch-free (``atan`` as ``atan2(., 1)``,
    :func:`~.soa_math.sin_cos`); with ``E = 0`` (a constant) the curvature term is left out, as it is exactly 0."""
    return magic_formula_b(x, stiffness / (C * peak), peak, C, E)


@njit(inline="always")
def magic_formula_b(x, B, peak, C, E):
    """:func:`magic_formula` with its ``B = stiffness / (C peak)`` given (constant over a step: computed once)."""
    Bx = B * x
    phi = Bx if E == 0.0 else Bx - E * (Bx - atan2(Bx, 1.0))
    return peak * sin_cos(C * atan2(phi, 1.0))[0]


@njit(inline="always")
def mf_terms(TH, i, U, US, mc, c):
    """:func:`vehicle_env.models.magic_formula.car_terms` of point ``i`` of run ``c`` (full theta): ``(delta, cos,
    sin, lf, lr, Bf, Br, CA, Df, Dr, FxF, FxR, 1 / m, 1 / J)``; the steering that acts is ``u[4] - b_delta`` (per point:
    ``b_delta`` may be estimated), the longitudinal forces are the Magic Formula of the four slips; the lateral
    law's ``B`` of each axle ``Bf, Br`` (in place of ``Cy``, which only enters through them)."""
    lf, lr, m, Cx, Cy, CA, J, mu = (TH[i, 0, c], TH[i, 1, c], TH[i, 2, c], TH[i, 3, c], TH[i, 4, c], TH[i, 5, c],
                                    TH[i, 6, c], TH[i, I_MU, c])
    delta = U[4, c] - TH[i, I_BDELTA, c]
    s, co = sin_cos(delta)
    w = 0.5 * m * GRAVITY / (lf + lr)
    Df, Dr = mu * (w * lr), mu * (w * lf)
    FxF = magic_formula(U[0, c], Cx, Df, MF_C_LON, MF_E_LON) + magic_formula(U[1, c], Cx, Df, MF_C_LON, MF_E_LON)
    FxR = magic_formula(U[2, c], Cx, Dr, MF_C_LON, MF_E_LON) + magic_formula(U[3, c], Cx, Dr, MF_C_LON, MF_E_LON)
    J = select(math.isnan(J), ((lf + lr) / 2.0) ** 2 * m, J)
    return (delta, co, s, lf, lr, Cy / (MF_C_LAT * Df), Cy / (MF_C_LAT * Dr), CA, Df, Dr, FxF, FxR, 1.0 / m, 1.0 / J)


@njit(inline="always")
def mf_load(wk, c):
    """The 14 terms of :func:`mf_terms` from the rows ``0 .. 13`` of ``wk``."""
    return (wk[0, c], wk[1, c], wk[2, c], wk[3, c], wk[4, c], wk[5, c], wk[6, c], wk[7, c], wk[8, c], wk[9, c],
            wk[10, c], wk[11, c], wk[12, c], wk[13, c])


@njit(inline="always")
def mf_axles(aF, aR, k):
    """The Magic-Formula tyre law: the axles' lateral forces ``(F_yF, F_yR)`` (two tyres each) of the slip angles."""
    Bf, Br, Df, Dr = k[5], k[6], k[8], k[9]
    return (2.0 * magic_formula_b(aF, Bf, Df, MF_C_LAT, MF_E_LAT), 2.0 * magic_formula_b(aR, Br, Dr, MF_C_LAT, MF_E_LAT))


@njit(inline="always")
def mf_forces(vx, vy, r, k):
    """:func:`vehicle_env.models.magic_formula.car_forces` with :func:`vehicle_env.models.body.body_derivatives`:
    ``(Y, vx_dot, vy_dot, r_dot)``."""
    delta, co, s, lf, lr, CA, FxF, FxR, inv_m, inv_J = k[0], k[1], k[2], k[3], k[4], k[7], k[10], k[11], k[12], k[13]
    aF = delta - atan2(vy + lf * r, vx)
    aR = -atan2(vy - lr * r, vx)
    FyF, FyR = mf_axles(aF, aR, k)
    lat_f = FxF * s + FyF * co
    X = FxF * co - FyF * s + FxR - CA * vx * vx
    Y = lat_f + FyR
    N = lf * lat_f - lr * FyR
    return Y, vy * r + X * inv_m, Y * inv_m - vx * r, N * inv_J


@njit
def mf_step_points(X, x0, TH, U, mc, OUT, o0, S, nc, wk):
    """:func:`step_points` of the four-wheel model with Magic-Formula tyres (full theta ``TH (S, 11, C)``)."""
    _fw_points(mf_terms, mf_load, mf_forces, X, x0, TH, U, U, mc, OUT, o0, S, nc, wk)


@njit
def mf_measure_points(X, x0, r0, TH, U, mc, Z, S, nc):
    """:func:`measure_points` of the Magic-Formula model (full theta): ``[vx, vy, r + b_r]`` (full-state) or ``[vx,
    Y / m + b_ay, r + b_r]`` (imu)."""
    imu = int(mc[1]) == IMU
    for i in range(S):
        r = r0 + i
        for c in range(nc):
            Z[i, 0, c] = X[r, x0, c]
            Z[i, 2, c] = X[r, x0 + 2, c] + TH[r, I_BR, c]
        if imu:
            for c in range(nc):
                k = mf_terms(TH, r, U, U, mc, c)
                Y = mf_forces(X[r, x0, c], X[r, x0 + 1, c], X[r, x0 + 2, c], k)[0]
                Z[i, 1, c] = Y / TH[r, 2, c] + TH[r, I_BAY, c]
        else:
            for c in range(nc):
                Z[i, 1, c] = X[r, x0 + 1, c]


# --------------------------------------------------------------------------- kinematic
@njit(inline="always")
def _kin_points(X, x0, TH, U, US, mc, OUT, o0, S, nc, wk):
    """:func:`estimators.kernels.model.kin_step` across runs; ``beta`` and ``sin beta`` depend on the parameters and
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
        _fw_points(fw_terms, fw_load, fw_forces, X, x0, TH, U, US, mc, OUT, o0, S, nc, wk)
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
