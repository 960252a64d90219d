"""Compiled per-sample kernels of the vehicle models: RK4 step, its exact Jacobians, the sensors.

Ports of :mod:`vehicle_env.models.four_wheel`, :mod:`vehicle_env.models.kinematic` and
:mod:`vehicle_env.models.integrate` (the readable numpy reference) to scalar numba code, one sample at
a time, in the same order of floating-point operations where that is natural; ``tests/test_compiled.py``
checks every function against the reference to 1e-12.

A model is described to a kernel by the float vector ``mc`` (:func:`model_config`):
``[model id (0 kinematic, 1 four-wheel), sensor id (0 full-state, 1 imu), dt, substeps, CA, J]``
with ``J = NaN`` for the derived inertia ``((lf + lr) / 2)^2 m``. A four-wheel ``theta`` of length 7
(``lf, lr, m, Cx, Cy, CA, J``) carries ``CA`` and ``J`` itself (a NaN ``J`` is derived).
"""

from __future__ import annotations

import math

import numpy as np

from ._nb import njit, select
from .elementary import atan2
from .linalg import copy1, copy2, mm

KINEMATIC, FOUR_WHEEL = 0, 1
FULL_STATE, IMU = 0, 1
MC_LEN = 6


def model_config(model) -> np.ndarray:
    """``mc`` of a :class:`~vehicle_env.models.VehicleModel` (see the module docstring)."""
    mid = KINEMATIC if model.name == "kinematic" else FOUR_WHEEL
    sid = IMU if model.sensor == "imu" else FULL_STATE
    CA = getattr(model, "CA", 0.5)
    J = getattr(model, "J", None)
    return np.array([mid, sid, model.dt, model.substeps, 0.5 if CA is None else CA,
                     np.nan if J is None else J], dtype=np.float64)


# --------------------------------------------------------------------------- four-wheel
@njit
def fw_params_row(TH, i, mc):
    """``(lf, lr, m, Cx, Cy, CA, J, derived)`` of row ``i`` of ``TH (S, ntheta)``; ``J`` resolved (derived where
    NaN). Rows of 2-D arrays rather than 1-D views in the kernels' inner loops: every array view costs numba two
    atomic reference-count updates, and in the per-point loops those were half of a filter step's time."""
    lf, lr, m, Cx, Cy = TH[i, 0], TH[i, 1], TH[i, 2], TH[i, 3], TH[i, 4]
    if TH.shape[1] >= 7:
        CA, J = TH[i, 5], TH[i, 6]
    else:
        CA, J = mc[4], mc[5]
    derived = math.isnan(J)
    if derived:
        J = ((lf + lr) / 2.0) ** 2 * m
    else:
        J = J + 0.0 * m
    return lf, lr, m, Cx, Cy, CA, J, derived


@njit
def fw_params(th, mc):
    """:func:`fw_params_row` of one ``theta (ntheta,)``."""
    return fw_params_row(th.reshape((1, th.shape[0])), 0, mc)


@njit
def fw_terms(u, th, mc):
    """:func:`vehicle_env.models.four_wheel.step_terms` of one sample."""
    return fw_terms_row(u, np.cos(u[4]), np.sin(u[4]), th.reshape((1, th.shape[0])), 0, mc)


@njit
def fw_terms_row(u, c, s, TH, i, mc):
    """:func:`fw_terms` of row ``i`` of ``TH``, with ``c, s`` the cosine and sine of the steering angle ``u[4]``."""
    lf, lr, m, Cx, Cy, CA, J, derived = fw_params_row(TH, i, mc)
    sF = u[0] + u[1]
    sR = u[2] + u[3]
    delta = u[4]
    FxF = Cx * sF
    Cy2 = 2.0 * Cy
    return (delta, lf, lr, CA, Cy2, FxF * c + Cx * sR, FxF * s, Cy2 * c, Cy2 * s, 1.0 / m, 1.0 / J)


# fw_forces and fw_f (and atan2) are inlined at numba IR level: the point loop of fw_step_points vectorises only
# with them in its body (LLVM does not inline numba's calls to them: 250 against 105 ns per point). The other
# helpers are left to LLVM: every numba-level inline copy is typed again, and inlining all of them cost 5 s of the
# dual UKF's cold compile.
@njit(inline="always")
def fw_forces(vx, vy, r, k):
    """:func:`vehicle_env.models.four_wheel.forces`: ``(aF, aR, lat_f, X, Y, N, vx_dot, vy_dot, r_dot)``."""
    delta, lf, lr, CA, Cy2, X0, lat0, Cy2c, Cy2s, inv_m, inv_J = k
    aF = delta - atan2(vy + lf * r, vx)
    aR = -atan2(vy - lr * r, vx)
    FyR = Cy2 * aR
    lat_f = lat0 + Cy2c * aF
    X = X0 - Cy2s * aF - CA * vx * vx
    Y = lat_f + FyR
    N = lf * lat_f - lr * FyR
    return aF, aR, lat_f, X, Y, N, vy * r + X * inv_m, Y * inv_m - vx * r, N * inv_J


@njit(inline="always")
def fw_f(vx, vy, r, k):
    o = fw_forces(vx, vy, r, k)
    return o[6], o[7], o[8]


@njit
def fw_step(x, u, th, mc, out):
    """One RK4 step of one sample: :func:`fw_step_points` of one point."""
    fw_step_points(x.reshape((1, x.shape[0])), u, th.reshape((1, th.shape[0])), mc, out.reshape((1, out.shape[0])),
                   np.empty((FW_POINT_ROWS, 1)))


#: rows of the work array of :func:`fw_step_points`: the 11 terms of :func:`fw_terms`, the state, the last stage's
#: derivative and the weighted sum of the stages'
FW_POINT_ROWS = 20


@njit
def fw_step_points(X, u, TH, mc, OUT, wk):
    """RK4 steps of the points ``X (S, >= 3)`` with their own ``TH (S, ntheta)`` into ``OUT (S, >= 3)``; ``wk
    (FW_POINT_ROWS, S)`` scratch. The arithmetic of :func:`fw_step`, laid out across the points (one row per
    quantity): one point's step is a chain of dependent divisions (the slip angles' ``atan2``) whose latency
    the CPU cannot hide, independent points side by side it can, and the loop over the points vectorises.
    The four stages run one after the other over all points, through one call site of the forces (one inlined
    copy to compile, not four), in the reference's order of operations: stage ``s`` at ``x + c_s k_{s-1}``,
    then ``x + h / 6 (k_1 + 2 k_2 + 2 k_3 + k_4)``."""
    S = X.shape[0]
    h = mc[2] / mc[3]
    c, s = np.cos(u[4]), np.sin(u[4])
    for i in range(S):
        k = fw_terms_row(u, c, s, TH, i, mc)
        for j in range(11):
            wk[j, i] = k[j]
        wk[11, i], wk[12, i], wk[13, i] = X[i, 0], X[i, 1], X[i, 2]
    for _ in range(int(mc[3])):
        for st in range(4):
            first = st == 0
            cs = h if st == 3 else 0.5 * h
            w = 1.0 if first or st == 3 else 2.0
            for i in range(S):
                k = (wk[0, i], wk[1, i], wk[2, i], wk[3, i], wk[4, i], wk[5, i], wk[6, i], wk[7, i], wk[8, i], wk[9, i],
                     wk[10, i])
                vx, vy, r = wk[11, i], wk[12, i], wk[13, i]
                ka, kb, kc = fw_f(select(first, vx, vx + cs * wk[14, i]), select(first, vy, vy + cs * wk[15, i]),
                                  select(first, r, r + cs * wk[16, i]), k)
                wk[14, i], wk[15, i], wk[16, i] = ka, kb, kc
                wk[17, i] = select(first, ka, wk[17, i] + w * ka)
                wk[18, i] = select(first, kb, wk[18, i] + w * kb)
                wk[19, i] = select(first, kc, wk[19, i] + w * kc)
        for i in range(S):
            wk[11, i] = wk[11, i] + (h / 6.0) * wk[17, i]
            wk[12, i] = wk[12, i] + (h / 6.0) * wk[18, i]
            wk[13, i] = wk[13, i] + (h / 6.0) * wk[19, i]
    for i in range(S):
        OUT[i, 0], OUT[i, 1], OUT[i, 2] = wk[11, i], wk[12, i], wk[13, i]


@njit
def fw_ode_jac(x, u, th, mc, f, A, Bm):
    """:func:`vehicle_env.models.four_wheel.ode_jac` of one sample into ``f (3,)``, ``A (3, 3)``, ``Bm (3, ntheta)``."""
    lf, lr, m, Cx, Cy, CA, Jv, derived = fw_params(th, mc)
    k = fw_terms(u, th, mc)
    vx, vy, r = x[0], x[1], x[2]
    aF, aR, lat_f, X, Y, N, f0, f1, f2 = fw_forces(vx, vy, r, k)
    f[0], f[1], f[2] = f0, f1, f2
    sF = u[0] + u[1]
    sR = u[2] + u[3]
    delta = u[4]
    c = np.cos(delta)
    s = np.sin(delta)
    FyR = k[4] * aR
    nf = vy + lf * r
    nr = vy - lr * r
    qf = 1.0 / (nf ** 2 + vx ** 2)
    qr = 1.0 / (nr ** 2 + vx ** 2)
    Cy2 = 2.0 * Cy
    # columns: vx, vy, r | lf, lr, m, Cx, Cy (, CA, J)
    daF = (nf * qf, -vx * qf, -lf * vx * qf, -r * vx * qf, 0.0, 0.0, 0.0, 0.0)
    daR = (nr * qr, -vx * qr, lr * vx * qr, 0.0, r * vx * qr, 0.0, 0.0, 0.0)
    half = (lf + lr) / 2.0
    nth = Bm.shape[1]
    for j in range(3 + nth):
        if j == 5:        # m: no force derivative
            dX = 0.0
            dY = 0.0
            dN = 0.0
        elif j >= 8:      # CA, J
            dX = -vx * vx if j == 8 else 0.0
            dY = 0.0
            dN = 0.0
        else:
            dFyF = Cy2 * daF[j]
            dFyR = Cy2 * daR[j]
            dX = -dFyF * s
            dY = dFyF * c + dFyR
            dN = lf * dFyF * c - lr * dFyR
            if j == 0:
                dX = dX - 2.0 * CA * vx
            elif j == 3:
                dN = dN + lat_f
            elif j == 4:
                dN = dN - FyR
            elif j == 6:
                dX = dX + sF * c + sR
                dY = dY + sF * s
                dN = dN + lf * sF * s
            elif j == 7:
                dX = dX - 2.0 * aF * s
                dY = dY + 2.0 * aF * c + 2.0 * aR
                dN = dN + lf * 2.0 * aF * c - lr * 2.0 * aR
        if j < 3:
            A[0, j] = dX / m
            A[1, j] = dY / m
            A[2, j] = dN / Jv
        else:
            p = j - 3
            if derived:
                dJ = half * m if p < 2 else (half ** 2 if p == 2 else 0.0)
            else:
                dJ = 1.0 if p == 6 else 0.0
            Bm[0, p] = dX / m
            Bm[1, p] = dY / m
            Bm[2, p] = dN / Jv - N / Jv ** 2 * dJ
    A[0, 1] += r
    A[0, 2] += vy
    A[1, 0] -= r
    A[1, 2] -= vx
    Bm[0, 2] = -X / m ** 2
    Bm[1, 2] = -Y / m ** 2


@njit
def fw_measure(x, u, th, mc, out):
    out[0] = x[0]
    out[2] = x[2]
    if int(mc[1]) == IMU:
        k = fw_terms(u, th, mc)
        o = fw_forces(x[0], x[1], x[2], k)
        out[1] = o[4] * k[9]
    else:
        out[1] = x[1]


# --------------------------------------------------------------------------- kinematic
@njit
def kin_f(psi, v, delta, a, lf, lr):
    beta = np.arctan(lr / (lf + lr) * np.tan(delta))
    heading = psi + beta
    return v * np.cos(heading), v * np.sin(heading), v / lr * np.sin(beta), a


@njit
def kin_step(x, u, th, mc, out):
    h = mc[2] / mc[3]
    delta, a = u[0], u[1]
    lf, lr = th[0], th[1]
    p0, p1, p2, p3 = x[0], x[1], x[2], x[3]
    for _ in range(int(mc[3])):
        a1, b1, c1, d1 = kin_f(p2, p3, delta, a, lf, lr)
        a2, b2, c2, d2 = kin_f(p2 + 0.5 * h * c1, p3 + 0.5 * h * d1, delta, a, lf, lr)
        a3, b3, c3, d3 = kin_f(p2 + 0.5 * h * c2, p3 + 0.5 * h * d2, delta, a, lf, lr)
        a4, b4, c4, d4 = kin_f(p2 + h * c3, p3 + h * d3, delta, a, lf, lr)
        p0 = p0 + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        p1 = p1 + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        p2 = p2 + (h / 6.0) * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
        p3 = p3 + (h / 6.0) * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
    out[0], out[1], out[2], out[3] = p0, p1, p2, p3


@njit
def kin_ode_jac(x, u, th, mc, f, A, Bm):
    """:func:`vehicle_env.models.kinematic.ode_jac` of one sample."""
    psi, v = x[2], x[3]
    delta, a = u[0], u[1]
    lf, lr = th[0], th[1]
    L = lf + lr
    t = np.tan(delta)
    rho = lr / L
    beta = np.arctan(rho * t)
    heading = psi + beta
    ch, sh = np.cos(heading), np.sin(heading)
    cb, sb = np.cos(beta), np.sin(beta)
    f[0], f[1], f[2], f[3] = v * ch, v * sh, v / lr * sb, a
    A[:, :] = 0.0
    A[0, 2] = -v * sh
    A[0, 3] = ch
    A[1, 2] = v * ch
    A[1, 3] = sh
    A[2, 3] = sb / lr
    dbeta_drho = t / (1.0 + (rho * t) ** 2)
    Bm[:, :] = 0.0
    for j in range(2):
        db = dbeta_drho * (-lr / L ** 2) if j == 0 else dbeta_drho * (lf / L ** 2)
        Bm[0, j] = -v * sh * db
        Bm[1, j] = v * ch * db
        Bm[2, j] = v / lr * cb * db
    Bm[2, 1] -= v * sb / lr ** 2


# --------------------------------------------------------------------------- generic
@njit
def step(x, u, th, mc, out):
    """One discrete RK4 step of the model ``mc``: ``out (nx,) = f(x, u, theta)``."""
    if int(mc[0]) == FOUR_WHEEL:
        fw_step(x, u, th, mc, out)
    else:
        kin_step(x, u, th, mc, out)


@njit
def step_points(X, u, TH, mc, OUT, wk):
    """:func:`step` of the points ``X (S, >= nx)`` (the states in the first ``nx`` columns) with their own ``TH (S,
    ntheta)`` into the first ``nx`` columns of ``OUT`` (``wk (FW_POINT_ROWS, S)`` scratch): the sigma points or
    particles of one run, side by side."""
    if int(mc[0]) == FOUR_WHEEL:
        fw_step_points(X, u, TH, mc, OUT, wk)
    else:
        for i in range(X.shape[0]):
            kin_step(X[i], u, TH[i], mc, OUT[i])


@njit
def measure_uses_theta(mc):
    """Whether the sensor's measurement depends on theta (the ``"imu"`` sensor's lateral acceleration)."""
    return int(mc[0]) == FOUR_WHEEL and int(mc[1]) == IMU


@njit
def measure_points(X, r0, u, TH, mc, Z):
    """:func:`measure` of the points ``X[r0 + i]`` (the states in the first ``nx`` columns) with their own
    ``TH[r0 + i]`` (read only where :func:`measure_uses_theta`) into ``Z[i]``, ``i < Z.shape[0]``."""
    if measure_uses_theta(mc):
        c, s = np.cos(u[4]), np.sin(u[4])
        for i in range(Z.shape[0]):
            r = r0 + i
            k = fw_terms_row(u, c, s, TH, r, mc)
            Z[i, 0], Z[i, 2] = X[r, 0], X[r, 2]
            Z[i, 1] = fw_forces(X[r, 0], X[r, 1], X[r, 2], k)[4] * k[9]
    else:
        for i in range(Z.shape[0]):
            for j in range(Z.shape[1]):
                Z[i, j] = X[r0 + i, j]


@njit
def measure(x, u, th, mc, out):
    """Noise-free measurement ``out (nz,)``."""
    if int(mc[0]) == FOUR_WHEEL:
        fw_measure(x, u, th, mc, out)
    else:
        for i in range(x.shape[0]):
            out[i] = x[i]


@njit
def ode_jac(x, u, th, mc, f, A, Bm):
    if int(mc[0]) == FOUR_WHEEL:
        fw_ode_jac(x, u, th, mc, f, A, Bm)
    else:
        kin_ode_jac(x, u, th, mc, f, A, Bm)


@njit
def _stage(Ak, prev_x, prev_p, Bk, c, dkx, dkp, tmp, tmpp):
    """``dkx = Ak (I + c prev_x)``, ``dkp = Bk + c Ak prev_p`` (one RK4 stage of the chain rule)."""
    n = Ak.shape[0]
    for i in range(n):
        for j in range(n):
            tmp[i, j] = (1.0 if i == j else 0.0) + c * prev_x[i, j]
    mm(Ak, tmp, dkx)
    mm(Ak, prev_p, tmpp)
    for i in range(n):
        for j in range(Bk.shape[1]):
            dkp[i, j] = Bk[i, j] + c * tmpp[i, j]


@njit
def jac_work(nx, npar):
    """Work arrays of :func:`step_jac_into` (and of :func:`measure_jac_into`'s imu sensor) for ``nx`` states and
    ``npar`` parameters."""
    return (np.empty(nx), np.empty(nx), np.empty((4, nx)), np.empty((4, nx, nx)), np.empty((4, nx, npar)),
            np.empty((4, nx, nx)), np.empty((4, nx, npar)), np.empty((nx, nx)), np.empty((nx, npar)),
            np.empty((nx, nx)), np.empty((nx, npar)))


@njit
def step_jac(x, u, th, mc, xo, F, G):
    """:func:`step_jac_into` allocating its work arrays."""
    step_jac_into(x, u, th, mc, xo, F, G, jac_work(x.shape[0], G.shape[1]))


@njit
def step_jac_into(x, u, th, mc, xo, F, G, jw):
    """RK4 step with its exact Jacobians (:func:`vehicle_env.models.integrate.rk4_step_jac`) of one sample:
    ``xo (nx,)``, ``F (nx, nx)``, ``G (nx, ntheta)``; ``jw`` the work arrays of :func:`jac_work`. The four
    stages go through one call site of the model Jacobian (a small compiled function and a short compile)."""
    nx = x.shape[0]
    npar = G.shape[1]
    h = mc[2] / mc[3]
    xc, xs, kk, A, Bs, dx, dp, tmp, tmpp, Fs, Gs = jw
    copy1(xc, x)
    cs = (0.0, 0.5 * h, 0.5 * h, h)
    for step_i in range(int(mc[3])):
        for s in range(4):
            c = cs[s]
            for i in range(nx):
                xs[i] = xc[i] if s == 0 else xc[i] + c * kk[s - 1, i]
            ode_jac(xs, u, th, mc, kk[s], A[s], Bs[s])
            if s == 0:
                copy2(dx[0], A[0])
                copy2(dp[0], Bs[0])
            else:   # dk_s/dx = A_s (I + c dk_{s-1}/dx), dk_s/dp = B_s + c A_s dk_{s-1}/dp
                _stage(A[s], dx[s - 1], dp[s - 1], Bs[s], c, dx[s], dp[s], tmp, tmpp)
        for i in range(nx):
            xc[i] = xc[i] + (h / 6.0) * (kk[0, i] + 2.0 * kk[1, i] + 2.0 * kk[2, i] + kk[3, i])
        for i in range(nx):
            for j in range(nx):
                Fs[i, j] = (1.0 if i == j else 0.0) + (h / 6.0) * (dx[0, i, j] + 2.0 * dx[1, i, j] + 2.0 * dx[2, i, j]
                                                                   + dx[3, i, j])
            for j in range(npar):
                Gs[i, j] = (h / 6.0) * (dp[0, i, j] + 2.0 * dp[1, i, j] + 2.0 * dp[2, i, j] + dp[3, i, j])
        if step_i == 0:
            copy2(F, Fs)
            copy2(G, Gs)
        else:
            mm(Fs, G, tmpp)
            for i in range(nx):
                for j in range(npar):
                    G[i, j] = tmpp[i, j] + Gs[i, j]
            mm(Fs, F, tmp)
            copy2(F, tmp)
    copy1(xo, xc)


@njit
def measure_jac(x, u, th, mc, z, Hx, Ht):
    """:func:`measure_jac_into` allocating the work arrays of the imu sensor (the full-state sensor needs none:
    its outputs stand in, untouched)."""
    if int(mc[0]) == FOUR_WHEEL and int(mc[1]) == IMU:
        measure_jac_into(x, u, th, mc, z, Hx, Ht, np.empty(3), np.empty((3, 3)), np.empty((3, Ht.shape[1])))
    else:
        measure_jac_into(x, u, th, mc, z, Hx, Ht, z, Hx, Ht)


@njit
def measure_jac_into(x, u, th, mc, z, Hx, Ht, f, A, Bm):
    """``z (nz,)``, ``Hx = dz/dx (nz, nx)``, ``Ht = dz/dtheta (nz, ntheta)`` of one sample; ``f (3,)``,
    ``A (3, 3)``, ``Bm (3, ntheta)`` work arrays of the imu sensor (unused by the full-state sensor)."""
    nx = x.shape[0]
    Hx[:, :] = 0.0
    Ht[:, :] = 0.0
    for i in range(nx):
        Hx[i, i] = 1.0
    if int(mc[0]) == FOUR_WHEEL and int(mc[1]) == IMU:
        fw_ode_jac(x, u, th, mc, f, A, Bm)
        vx, r = x[0], x[2]
        z[0], z[1], z[2] = vx, f[1] + vx * r, r
        Hx[1, 0] = A[1, 0] + r
        Hx[1, 1] = A[1, 1]
        Hx[1, 2] = A[1, 2] + vx
        for j in range(Ht.shape[1]):
            Ht[1, j] = Bm[1, j]
    else:
        for i in range(nx):
            z[i] = x[i]
