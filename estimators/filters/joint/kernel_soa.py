"""Compiled joint UKF across runs (structure of arrays): the batched twin of
:func:`estimators.filters.joint.kernel.jukf_rows`, the same filter (:class:`estimators.filters.joint.filters.JointUKF` is the reference)
with the runs of a chunk side by side in the innermost loops (:mod:`estimators.kernels.soa_common`).

Work arrays (``C`` runs per chunk, ``n = nx + k``, ``S = 2n + 1``): the belief ``A (n, C)``, ``PA (n, n, C)``;
the sigma points ``SA, SF (S, n, C)`` and their parameters ``TH (S, ntheta, C)``; the predicted ``AP (n, C)``,
``PP (n, n, C)``; the measurement points ``ZS (S, nz, C)``, ``ZH (nz, C)``, ``SZ (nz, nz, C)``, ``CC (n, nz,
C)``; the posterior ``AN (n, C)``, ``PN (n, n, C)``. The step (:func:`_jukf_step`) is the per-run kernel's
(:func:`estimators.filters.joint.kernel._ukf`, ``_gated`` and ``joint_row``'s finish) line for line: the frozen
parameter block of a run whose parameter filter is off, the gate, the clip and the put-back of frozen
parameters are selects across runs instead of branches. A run whose step needs the reference (a Cholesky that
fails, a posterior that is not positive definite or not finite) stops its chunk at that step.
"""

from __future__ import annotations

import math

import numpy as np

from ...kernels import soa_model as SM
from ...kernels._nb import njit, select
from ...kernels.common import est_index, sizes, ukf_weights
from ...kernels.health import health_step
from ...kernels.layout import (
    DI_PON,
    G_GAMMA,
    G_NREQ,
    G_NS,
    G_NU,
    G_OFF_GATE,
    G_OFF_MC,
    G_SWON,
    G_W,
    ST_FALLBACK,
    ST_OK,
)
from ...kernels.model import MC_LEN, measure_uses_theta
from ...kernels.soa_common import (
    CHUNK,
    chunk_constants,
    chunk_inputs,
    chunk_rows,
    from_soa,
    load_chunk,
    set_status,
    store_chunk,
    thetas,
    to_soa,
    vec_from_soa,
    vec_to_soa,
    whiten_chunk,
    whiten_work,
    write_outputs,
)
from ...kernels.soa_linalg import (
    cholesky,
    condition,
    condition_work,
    cross_covariance,
    sigma_points,
    symmetrize,
    unscented_transform,
)

from .kernel import FROZEN_VAR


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
def _jukf_step(g, mc, idx, U, Z, OBS, nmiss, on, A, PA, F, Lb, Q, R, thk, lo, hi, nx, k, nc, wk):
    """One joint UKF step of the chunk into ``AN, PN`` (``A, PA`` untouched): predict, gated update, repair check,
    clip, frozen parameters put back. Returns ``nis (C,)``, ``accepted (C,)`` (1.0 / 0.0); ``bad[c] = 1`` where the
    reference must do this step. The innovation ``Y = wk[13]`` and its covariance ``SZ = wk[11]`` are left for the
    whitening (:func:`~estimators.kernels.soa_common.whiten_chunk`)."""
    n = nx + k
    nz = Z.shape[0]
    S, Wm, Wc, scale = ukf_weights(g)
    gate = int(g[G_OFF_GATE])
    PA0, SA, SF, TH, US, pw, L, AP, PP, ZS, ZH, SZ, CC, Y, AN, PN, K, nis, acc, bad, cw = wk
    for c in range(nc):
        bad[c] = 0.0
    _prior(PA, on, nx, k, PA0, nc)
    sigma_points(A, PA0, scale, SA, L, bad, nc)
    thetas(thk, idx, SA, nx, TH, S, nc)
    SM.input_terms(mc, U, US, nc)
    SM.step_points(SA, 0, TH, U, US, mc, SF, 0, S, nc, pw)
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
    if measure_uses_theta(mc):
        thetas(thk, idx, SF, nx, TH, S, nc)
    SM.measure_points(SF, 0, 0, TH, U, US, mc, ZS, S, nc)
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
def jukf_soa_rows(b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo,
                  st):
    """The joint UKF's kernel across runs: the runs ``b0 .. b1 - 1`` in chunks of :data:`CHUNK` (the arguments of
    :func:`estimators.filters.joint.kernel.jukf_rows`)."""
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
            nis, acc, bad = _jukf_step(g, mc, idx, U, Z, OBS, nmiss, on, A, PA, F, Lb, Q, R, thk, lo, hi, nx, k, nc,
                                       wk)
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
                if g[G_SWON] != 0.0:     # over the requested parameters (the considered ones never shrink)
                    for j in range(nreq):
                        rel_max = max(rel_max, math.sqrt(PA[nx + j, nx + j, c]))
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
