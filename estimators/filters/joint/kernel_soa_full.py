"""Compiled joint UKF of the full parameter layout across runs (structure of arrays): the batched twin of
:func:`estimators.filters.joint.kernel_full.jukf_full_rows` without a latent input, the runs of a chunk side by side
in the innermost loops as :mod:`estimators.filters.joint.kernel_soa` (the classic layout's, which this module leaves as
it is), with the full layout's model across runs (:mod:`estimators.kernels.soa_model`: the Magic-Formula step and
sensors :func:`~estimators.kernels.soa_model.mf_step_points`, :func:`~estimators.kernels.soa_model.mf_measure_points`;
the linear law of the full layout here, the steering offset ``b_delta`` per point) and the parameters in their own
space (``exp`` for the positive ones, the identity for the signed offsets). A latent input runs the per-run kernel.
"""

from __future__ import annotations

import math

import numpy as np

from ...kernels import model_full as MF
from ...kernels import soa_model as SM
from ...kernels._nb import njit, select
from ...kernels.common import est_index, sizes
from ...kernels.health import health_step
from ...kernels.layout import (DI_PON, G_GAMMA, G_NREQ, G_NS, G_NU, G_OFF_GATE, G_OFF_MC, G_OFF_WC, G_OFF_WM, G_SCALE,
                               G_SWON, G_W, ST_FALLBACK, ST_OK)
from ...kernels.model import IMU, MC_LEN
from ...kernels.soa_common import (CHUNK, chunk_constants, chunk_inputs, chunk_rows, from_soa, load_chunk, set_status,
                                   store_chunk, to_soa, vec_from_soa, vec_to_soa, whiten_chunk, whiten_work,
                                   write_outputs)
from ...kernels.soa_linalg import (cholesky, condition, condition_work, cross_covariance, sigma_points, symmetrize,
                                   unscented_transform)
from ...kernels.soa_math import exp, sin_cos

from .kernel import FROZEN_VAR


@njit(inline="always")
def point_thetas(thk, idx, logm, A, off, TH, S, nc):
    """:func:`estimators.kernels.soa_common.thetas` with each parameter in its space (``exp`` where ``logm``)."""
    nth = thk.shape[0]
    k = idx.shape[0]
    for i in range(S):
        for j in range(nth):
            for c in range(nc):
                TH[i, j, c] = thk[j, c]
        for j in range(k):
            col = idx[j]
            if logm[j] != 0.0:
                for c in range(nc):
                    TH[i, col, c] = exp(A[i, off + j, c])
            else:
                for c in range(nc):
                    TH[i, col, c] = A[i, off + j, c]


@njit(inline="always")
def lin_terms(TH, i, U, US, mc, c):
    """:func:`estimators.kernels.soa_model.fw_terms` of the full layout: the steering that acts ``u[4] - b_delta`` of
    the point (its cosine and sine per point)."""
    lf, lr, m, Cx, Cy, CA, J = TH[i, 0, c], TH[i, 1, c], TH[i, 2, c], TH[i, 3, c], TH[i, 4, c], TH[i, 5, c], TH[i, 6, c]
    delta = U[4, c] - TH[i, SM.I_BDELTA, c]
    J = select(math.isnan(J), ((lf + lr) / 2.0) ** 2 * m, J + 0.0 * m)
    s, co = sin_cos(delta)
    sF = U[0, c] + U[1, c]
    sR = U[2, c] + U[3, c]
    FxF = Cx * sF
    Cy2 = 2.0 * Cy
    return (delta, lf, lr, CA, Cy2, FxF * co + Cx * sR, FxF * s, Cy2 * co, Cy2 * s, 1.0 / m, 1.0 / J)


@njit
def lin_step_points(X, TH, U, mc, OUT, S, nc, wk):
    """The linear-tyre step of the full layout across runs (:func:`estimators.kernels.soa_model.step_points`)."""
    SM._fw_points(lin_terms, SM.fw_load, SM.fw_forces, X, 0, TH, U, U, mc, OUT, 0, S, nc, wk)


@njit
def lin_measure_points(X, TH, U, mc, Z, S, nc):
    """The sensors of the linear-tyre full layout across runs: ``[vx, vy, r + b_r]`` or ``[vx, ay + b_ay, r + b_r]``."""
    imu = int(mc[1]) == IMU
    for i in range(S):
        for c in range(nc):
            Z[i, 0, c] = X[i, 0, c]
            Z[i, 2, c] = X[i, 2, c] + TH[i, SM.I_BR, c]
        if imu:
            for c in range(nc):
                k = lin_terms(TH, i, U, U, mc, c)
                Z[i, 1, c] = SM.fw_forces(X[i, 0, c], X[i, 1, c], X[i, 2, c], k)[0] * k[9] + TH[i, SM.I_BAY, c]
        else:
            for c in range(nc):
                Z[i, 1, c] = X[i, 1, c]


@njit
def _prior(PA, on, nx, k, PA0, nc):
    """``PA0``: the prior covariance of the step (``joint._prior``): where the parameter filter is off (``on[c]``
    0.0) the cross terms are 0 and the parameter block ``FROZEN_VAR I``."""
    n = nx + k
    for i in range(n):
        for j in range(n):
            frozen = FROZEN_VAR if i == j else 0.0
            if i < nx and j < nx:
                for c in range(nc):
                    PA0[i, j, c] = PA[i, j, c]
            else:
                for c in range(nc):
                    PA0[i, j, c] = select(on[c] != 0.0, PA[i, j, c], frozen)


@njit
def _jukf_step(g, mc, tyre, idx, logm, U, Z, OBS, nmiss, on, A, PA, F, Lb, Q, R, thk, lo, hi, nx, k, nc, wk):
    """One joint UKF step of the chunk into ``AN, PN`` (``A, PA`` untouched): predict, gated update, repair check,
    clip, frozen parameters put back. Returns ``nis (C,)``, ``accepted (C,)`` (1.0 / 0.0); ``bad[c] = 1`` where the
    reference must do this step. The innovation ``Y = wk[13]`` and its covariance ``SZ = wk[11]`` are left for the
    whitening (:func:`~estimators.kernels.soa_common.whiten_chunk`)."""
    n = nx + k
    nz = Z.shape[0]
    S = int(g[G_NS])
    Wm = g[int(g[G_OFF_WM]):int(g[G_OFF_WM]) + S]
    Wc = g[int(g[G_OFF_WC]):int(g[G_OFF_WC]) + S]
    scale = g[G_SCALE]
    gate = int(g[G_OFF_GATE])
    PA0, SA, SF, TH, US, pw, L, AP, PP, ZS, ZH, SZ, CC, Y, AN, PN, K, nis, acc, bad, cw = wk
    for c in range(nc):
        bad[c] = 0.0
    _prior(PA, on, nx, k, PA0, nc)
    sigma_points(A, PA0, scale, SA, L, bad, nc)
    point_thetas(thk, idx, logm, SA, nx, TH, S, nc)
    if tyre == MF.MAGIC_FORMULA:
        SM.mf_step_points(SA, 0, TH, U, mc, SF, 0, S, nc, pw)
    else:
        lin_step_points(SA, TH, U, mc, SF, S, nc, pw)
    for i in range(S):
        for j in range(nx, n):
            for c in range(nc):
                SF[i, j, c] = SA[i, j, c]
    unscented_transform(SF, n, Wm, Wc, AP, PP, nc)
    for i in range(nx):
        for j in range(nx):
            for c in range(nc):
                PP[i, j, c] += Q[i, j, c]
    for j in range(k):
        for c in range(nc):
            PP[nx + j, nx + j, c] += select(on[c] != 0.0, F[c, Lb + j], 0.0)
    sigma_points(AP, PP, scale, SF, L, bad, nc)
    point_thetas(thk, idx, logm, SF, nx, TH, S, nc)
    if tyre == MF.MAGIC_FORMULA:
        SM.mf_measure_points(SF, 0, 0, TH, U, mc, ZS, S, nc)
    else:
        lin_measure_points(SF, TH, U, mc, ZS, S, nc)
    unscented_transform(ZS, nz, Wm, Wc, ZH, SZ, nc)
    for i in range(nz):
        for c in range(nc):
            Y[i, c] = Z[i, c] - ZH[i, c]
        for j in range(nz):
            for c in range(nc):
                SZ[i, j, c] += R[i, j, c]
    cross_covariance(SF, n, AP, ZS, ZH, Wc, CC, nc)
    condition(AP, PP, Y, SZ, CC, OBS, AN, PN, K, nis, cw, bad, nc)
    # the gate (GaussianEstimator._gated_condition): a rejected run is conditioned on nothing, i.e. it keeps the
    # prediction (K = 0)
    for c in range(nc):
        acc[c] = 0.0 if nis[c] > g[gate + OBS.shape[0] - nmiss[c]] else 1.0
    for i in range(n):
        for c in range(nc):
            AN[i, c] = select(acc[c] != 0.0, AN[i, c], AP[i, c])
        for j in range(n):
            for c in range(nc):
                PN[i, j, c] = select(acc[c] != 0.0, PN[i, j, c], PP[i, j, c])
    # JointUKF._finish: the reference would repair a posterior that is not positive definite
    symmetrize(PN, nc)
    cholesky(PN, 1.0, L, bad, nc)
    for j in range(k):
        for c in range(nc):
            v = min(max(AN[nx + j, c], lo[j, c]), hi[j, c])
            AN[nx + j, c] = select(on[c] != 0.0, v, A[nx + j, c])
    for i in range(n):          # frozen: the stored parameter block, no cross terms
        for j in range(n):
            if i >= nx and j >= nx:
                for c in range(nc):
                    PN[i, j, c] = select(on[c] != 0.0, PN[i, j, c], PA[i, j, c])
            elif i >= nx or j >= nx:
                for c in range(nc):
                    PN[i, j, c] = select(on[c] != 0.0, PN[i, j, c], 0.0)
    # Estimator._belief_finite: a sum is finite iff all its terms are
    for c in range(nc):
        acc_c = nis[c]
        bad[c] = select(math.isfinite(acc_c), bad[c], 1.0)
    for i in range(n):
        for c in range(nc):
            bad[c] = select(math.isfinite(AN[i, c]), bad[c], 1.0)
    return nis, acc, bad


@njit(entry=True)
def jukf_full_soa_rows(b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio,
                       hbo, st):
    """The joint UKF's kernel of the full layout across runs (no latent input): the runs ``b0 .. b1 - 1`` in chunks of
    :data:`CHUNK` (the arguments of :func:`estimators.filters.joint.kernel.jukf_rows`)."""
    nx, nz, k, nth = sizes(g)
    n = nx + k
    S = int(g[G_NS])
    nu = int(g[G_NU])
    W = int(g[G_W])
    nreq = int(g[G_NREQ])
    mc = g[int(g[G_OFF_MC]):int(g[G_OFF_MC]) + MC_LEN]
    gamma = g[G_GAMMA]
    dt = mc[2]
    idx = est_index(g)
    C = min(CHUNK, max(b1 - b0, 1))
    Lb = n + n * n
    F, I, CB = chunk_rows(sf_in, si_in, cst, C)
    A, PA = np.empty((n, C)), np.empty((n, n, C))
    Q, R, thk = np.empty((nx, nx, C)), np.empty((nz, nz, C)), np.empty((nth, C))
    lo, hi = np.empty((k, C)), np.empty((k, C))
    U, Z, OBS, nmiss, on = np.empty((nu, C)), np.empty((nz, C)), np.empty((nz, C)), np.empty(C, np.int64), np.empty(C)
    wk = (np.empty((n, n, C)), np.empty((S, n, C)), np.empty((S, n, C)), np.empty((S, nth, C)), np.empty((4, C)),
          np.empty((SM.POINT_ROWS, C)), np.empty((n, n, C)), np.empty((n, C)), np.empty((n, n, C)),
          np.empty((S, nz, C)), np.empty((nz, C)), np.empty((nz, nz, C)), np.empty((n, nz, C)), np.empty((nz, C)),
          np.empty((n, C)), np.empty((n, n, C)), np.empty((n, nz, C)), np.empty(C), np.empty(C), np.empty(C),
          condition_work(n, nz, C))
    phi1 = np.empty(k)
    oe = nx * nx + nz * nz + nth + 2 * k      # the constant row's full-layout part (kernel_full's layout, nl = 0)
    tyre = int(cst[b0, oe])
    logm = np.empty(k)
    all_log, counted = True, False
    for j in range(k):
        logm[j] = cst[b0, oe + 2 + j]
        all_log = all_log and logm[j] != 0.0
        counted = counted or (j < nreq and logm[j] != 0.0)
    ww = whiten_work(nz, C)
    EV, LD = ww[4], ww[5]
    zero = np.zeros(C)
    for b in range(b0, b1, C):
        nc = min(C, b1 - b)
        load_chunk(b, nc, sf_in, si_in, cst, F, I, CB)
        vec_to_soa(F, 0, A, nc)
        to_soa(F, n, PA, nc)
        chunk_constants(CB, nx, nz, nth, k, Q, R, thk, lo, hi, nc)
        stop, code, run, ch = T, ST_OK, -1, 0
        for t in range(T):
            code, run, ch = chunk_inputs(us, zs, t, b, nc, U, Z, OBS, nmiss)
            if code != ST_OK:
                stop = t
                break
            for c in range(nc):
                on[c] = 1.0 if I[c, DI_PON] != 0 else 0.0
            nis, acc, bad = _jukf_step(g, mc, tyre, idx, logm, U, Z, OBS, nmiss, on, A, PA, F, Lb, Q, R, thk, lo,
                                       hi, nx, k, nc, wk)
            # the innovation y = z - z_hat and S (with R) whitened: the log-likelihood and the whiteness test
            whiten_chunk(wk[13], wk[11], wk[11], zero, OBS, acc, bad, nc, ww)
            failed = False
            for c in range(nc):
                failed |= bad[c] != 0.0
            if failed:
                stop, code, run = t, ST_FALLBACK, -1
                break
            AN, PN = wk[14], wk[15]
            for i in range(n):
                for c in range(nc):
                    A[i, c] = AN[i, c]
                for j in range(n):
                    for c in range(nc):
                        PA[i, j, c] = PN[i, j, c]
            pos = (pos0 + t) % W
            for c in range(nc):
                df = F[c, Lb:]
                for j in range(k):
                    df[j] = df[j] * gamma
                rel_max = 0.0
                if g[G_SWON] != 0.0:     # the requested log parameters (kernel_full._row)
                    if counted:
                        for j in range(nreq):
                            if logm[j] != 0.0:
                                rel_max = max(rel_max, math.sqrt(PA[nx + j, nx + j, c]))
                    elif not all_log:
                        rel_max = math.inf
                for j in range(k):
                    phi1[j] = A[nx + j, c]
                dof = nz - nmiss[c]
                health_step(g, df, I[c], pos, nis[c], dof, acc[c] != 0.0, nmiss[c], phi1, rel_max, dt, hfo, hio,
                            hbo, t, b + c, EV[c], LD[c])
            write_outputs(A, PA, 0, A, PA, nx, t, b, nc, xo, Po, tho, thco)
        vec_from_soa(A, F, 0, nc)
        from_soa(PA, F, n, nc)
        store_chunk(b, nc, F, I, sf_out, si_out)
        set_status(st, b, nc, stop, code, run, ch)
