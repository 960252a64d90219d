"""Compiled dual UKF across runs (structure of arrays): the batched twin of :func:`estimators.filters.dual.kernel.dukf_rows`,
the same filter (:class:`estimators.filters.dual.ukf.DualUKF` is the reference, every option: ``recurrent``,
``cross_covariance``, ``param_innovation``, ``redraw``, both sigma-point kinds, the switch-off and the considered
parameters) with the runs of a chunk side by side in the innermost loops (:mod:`estimators.kernels.soa_common`).

Work arrays (``C`` runs per chunk): the belief ``X (nx, C)``, ``P (nx, nx, C)``, ``PHI (k, C)``, ``PPHI (k, k, C)``,
``D (nx, k, C)``; the state and parameter sigma points through the model in one array ``XS (Sx + Sp, nx, C)``
(parameters ``TH (Sx + Sp, ntheta, C)``, results ``XO``), the parameter points ``SP (Sp, k, C)``, the
measurement points ``ZS (Sx, nz, C)``, ``ZP (Sp, nz, C)``. The step (:func:`_dukf_step`) is the per-run kernel's
(:func:`estimators.filters.dual.kernel._dual_step` and ``_prepare``) line for line, writing the new belief into
``XN, PN, PHN, PPN, DN`` (the old one untouched, so a chunk that stops keeps it); what depends on whether a run's
parameter filter is on (the absorption of ``D Pphi D^T``, the random walk, the parameter update, the
re-anchoring) is a select across runs. Where the per-run kernel stops a run (a Cholesky or a solve that fails,
non-finite numbers), this kernel stops the chunk.
"""

from __future__ import annotations

import math

import numpy as np

from ...kernels import soa_model as SM
from ...kernels._nb import njit, select
from ...kernels.common import est_index, sizes
from ...kernels.health import health_step
from ...kernels.layout import (DI_PON, G_CROSS, G_GAMMA, G_NREQ, G_NS, G_NS2, G_NU, G_OFF_GATE, G_OFF_MC,
                               G_PINNOV_STATE, G_REDRAW, G_SCALE, G_SCALE2, G_SWON, G_W, ST_FALLBACK, ST_OK)
from ...kernels.model import MC_LEN
from ...kernels.soa_common import (CHUNK, chunk_constants, chunk_inputs, chunk_rows, from_soa, load_chunk, set_status,
                                   store_chunk, thetas, to_soa, vec_from_soa, vec_to_soa, whiten_chunk, whiten_work,
                                   write_outputs)
from ...kernels.soa_linalg import (add_matrix, add_sandwich, condition, condition_work, copy_into, copy_vec,
                                   cross_covariance, flag_nonfinite, flag_nonfinite_vec, innovation, matmul, quad_form,
                                   sigma_points, solve_spd, symmetrize, unscented_transform, where, where_vec)

from .kernel_head import dual_flags, dual_weights


@njit
def _point_cross(Y, r0, SP, PHI, Wc, out, nc):
    """``out (n, k, C) = sum_i Wc_i (Y_{r0+i} - Y_{r0})(SP_i - PHI)^T`` (:func:`estimators.filters.dual.kernel._point_cross`)."""
    for a in range(out.shape[0]):
        for j in range(out.shape[1]):
            for c in range(nc):
                out[a, j, c] = 0.0
            for i in range(SP.shape[0]):
                for c in range(nc):
                    out[a, j, c] += (Y[r0 + i, a, c] - Y[r0, a, c]) * ((SP[i, j, c] - PHI[j, c]) * Wc[i])


@njit
def _prepare(g, on, F, Lb, P, D, PPHI, P1, D1, PPP, PPR, DP, RHS, DS, DPD, L, bad, nc):
    """:func:`estimators.filters.dual.kernel._prepare` across runs, into new arrays: ``P1, D1`` the belief after the
    absorption of ``D Pphi D^T`` where the parameter filter is off (cross covariance kept), ``PPP`` ``Pphi^-``, ``PPR``
    ``P'`` and ``DP`` ``D'`` (the conditional state belief given ``phi^-``). Where ``D`` is zero the absorption is the
    identity (``P`` is stored symmetric), so it is applied to every run that is off."""
    nx, k = P.shape[0], PPHI.shape[0]
    cross = g[G_CROSS] != 0.0
    if cross:
        add_sandwich(P, D, PPHI, DS, DPD, nc)
        symmetrize(DPD, nc)
        where(on, P, DPD, P1, nc)
        where(on, D, D, D1, nc, True)
    else:
        copy_into(P, P1, nc)
        copy_into(D, D1, nc)
    copy_into(PPHI, PPP, nc)
    for i in range(k):
        for c in range(nc):
            PPP[i, i, c] = PPHI[i, i, c] + select(on[c] != 0.0, F[c, Lb + i], 0.0)
    if cross:
        # D' = D Pphi (Pphi^-)^-1: solve Pphi^- D'^T = Pphi D^T; P' = P + sym((D' diag(qp)) D^T)
        matmul(PPHI, D1, RHS, nc, True)
        solve_spd(PPP, RHS, L, bad, nc)
        copy_into(RHS, DP, nc, True)
        for i in range(nx):
            for j in range(nx):
                for c in range(nc):
                    DPD[i, j, c] = 0.0
                for l in range(k):
                    for c in range(nc):
                        DPD[i, j, c] += DP[i, l, c] * select(on[c] != 0.0, F[c, Lb + l], 0.0) * D1[j, l, c]
        symmetrize(DPD, nc)
        copy_into(P1, PPR, nc)
        add_matrix(PPR, DPD, nc)
    else:
        copy_into(P1, PPR, nc)
        copy_into(D1, DP, nc)


@njit
def _dukf_step(g, mc, idx, U, Z, OBS, nmiss, on, F, Lb, X, P, PHI, PPHI, D, Q, R, thk, lo, hi, nc, wk):
    """One dual UKF step of the chunk into ``XN, PN, PHN, PPN, DN`` (the belief ``X, P, PHI, PPHI, D`` untouched).
    Returns ``nis (C,)``, ``accepted (C,)`` (1.0 / 0.0), ``bad (C,)`` (1.0: the reference must do this step)."""
    nx, nz, k, nth = sizes(g)
    Sx, Sp, Wm, Wc, Wm2, Wc2 = dual_weights(g)
    recurrent, cross, pstate = dual_flags(g)
    gate = int(g[G_OFF_GATE])
    ((P1, D1, PPP, PPR, DP, RHS, DS, DPD, Lx, Lk, XP, PPd, ZH, SZ, CC, Y, ZHP, SPZ, YP, CP, CX, CZ, USED),
     (XN, PN, PHN, PPN, DN, KS, KP, nis, nisj, acc, bad), (SP, XS, TH, XO, ZS, ZP, US, pw), cwx, cwp) = wk
    for c in range(nc):
        bad[c] = 0.0
    # 1. parameter prediction and the conditional state belief given the random-walked parameters
    _prepare(g, on, F, Lb, P, D, PPHI, P1, D1, PPP, PPR, DP, RHS, DS, DPD, Lk, bad, nc)
    sigma_points(PHI, PPP, g[G_SCALE2], SP, Lk, bad, nc)
    # 2. state sigma points (at theta) and the parameter points (each at its own theta) through the model at once
    sigma_points(X, PPR, g[G_SCALE], XS, Lx, bad, nc)
    thetas(thk, idx, PHI.reshape((1, k, PHI.shape[1])), 0, TH, 1, nc)      # the state points': theta of the mean
    for i in range(1, Sx):
        for j in range(nth):
            for c in range(nc):
                TH[i, j, c] = TH[0, j, c]
    for i in range(Sp):
        for a in range(nx):
            for c in range(nc):
                XS[Sx + i, a, c] = X[a, c]
            if recurrent:      # the previous state each parameter sigma point would have produced
                for j in range(k):
                    for c in range(nc):
                        XS[Sx + i, a, c] += (SP[i, j, c] - PHI[j, c]) * DP[a, j, c]
    thetas(thk, idx, SP, 0, TH[Sx:], Sp, nc)
    SM.input_terms(mc, U, US, nc)
    SM.step_points(XS, 0, TH, U, US, mc, XO, 0, Sx + Sp, nc, pw)
    SM.measure_points(XO, 0, Sx, TH, U, US, mc, ZP, Sp, nc)
    unscented_transform(XO, nx, Wm, Wc, XP, PPd, nc)
    for i in range(nx):
        for j in range(nx):
            for c in range(nc):
                PPd[i, j, c] += Q[i, j, c]
    if g[G_REDRAW] != 0.0:      # the state points redrawn into the first Sx rows (the parameter points' stay)
        sigma_points(XP, PPd, g[G_SCALE], XO, Lx, bad, nc)
    SM.measure_points(XO, 0, 0, TH, U, US, mc, ZS, Sx, nc)      # TH[:Sx]: theta
    unscented_transform(ZS, nz, Wm, Wc, ZH, SZ, nc)
    innovation(Z, ZH, SZ, R, Y, nc)
    cross_covariance(XO, nx, XP, ZS, ZH, Wc, CC, nc)
    condition(XP, PPd, Y, SZ, CC, OBS, XN, PN, KS, nis, cwx, bad, nc)
    # the parameter filter's predicted measurement and innovation covariance (S_x or R as noise)
    unscented_transform(ZP, nz, Wm2, Wc2, ZHP, SPZ, nc)
    innovation(Z, ZHP, SPZ, SZ if pstate else R, YP, nc)
    if cross and pstate:    # NIS against the joint predictive covariance S_x + H_p Pphi^- H_p^T (where on)
        quad_form(Y, SPZ, OBS, nisj, cwp, bad, nc)
        for c in range(nc):
            nis[c] = select(on[c] != 0.0, nisj[c], nis[c])
    for c in range(nc):
        acc[c] = 0.0 if nis[c] > g[gate + nz - nmiss[c]] else 1.0
    for i in range(nz):
        for c in range(nc):
            USED[i, c] = select(acc[c] != 0.0, OBS[i, c], 0.0)
    # rejected: prediction only (conditioned on nothing: K = 0)
    where_vec(acc, XN, XP, XN, nc)
    where(acc, PN, PPd, PN, nc)
    where(acc, KS, KS, KS, nc, True)
    symmetrize(PN, nc)
    # 3. parameter update
    cross_covariance(SP, k, PHI, ZP, ZHP, Wc2, CP, nc)
    condition(PHI, PPP, YP, SPZ, CP, USED, PHN, PPN, KP, nisj, cwp, bad, nc)
    symmetrize(PPN, nc)
    if recurrent:
        # D^- = Cov(X, phi) Pphi^-1, D^+ = D^- - K_x Cov(Z, phi) Pphi^-1 (statistical linearisation)
        _point_cross(XO, Sx, SP, PHI, Wc2, CX, nc)
        _point_cross(ZP, 0, SP, PHI, Wc2, CZ, nc)
        matmul(KS, CZ, DS, nc)          # DS (nx, k): scratch here
        for j in range(k):
            for a in range(nx):
                for c in range(nc):
                    RHS[j, a, c] = CX[a, j, c] - DS[a, j, c]
        solve_spd(PPP, RHS, Lk, bad, nc)
    for c in range(nc):                 # nisj from here: whether D^+ is finite
        nisj[c] = 1.0
    if recurrent:
        for a in range(nx):
            for j in range(k):
                for c in range(nc):
                    nisj[c] = select(math.isfinite(RHS[j, a, c]), nisj[c], 0.0)
    for j in range(k):
        for c in range(nc):
            v = min(max(PHN[j, c], lo[j, c]), hi[j, c])
            PHN[j, c] = select(on[c] != 0.0, v, PHI[j, c])
    # the new D: D^+ where on, recurrent and finite, else D after the absorption; the state re-anchored there
    for a in range(nx):
        for j in range(k):
            for c in range(nc):
                upd = (on[c] != 0.0) & (nisj[c] != 0.0)
                DN[a, j, c] = select(upd, RHS[j, a, c], D1[a, j, c]) if recurrent else D1[a, j, c]
        if recurrent and cross:
            for c in range(nc):
                KP[0, 0, c] = 0.0
            for j in range(k):
                for c in range(nc):
                    KP[0, 0, c] += (PHN[j, c] - PHI[j, c]) * RHS[j, a, c]
            for c in range(nc):
                upd = (on[c] != 0.0) & (nisj[c] != 0.0)
                XN[a, c] = select(upd, XN[a, c] + KP[0, 0, c], XN[a, c])
    where(on, PPN, PPHI, PPN, nc)
    # Estimator._belief_finite
    for c in range(nc):
        bad[c] = select(math.isfinite(nis[c]), bad[c], 1.0)
    flag_nonfinite_vec(XN, bad, nc)
    flag_nonfinite(PN, bad, nc)
    flag_nonfinite(DN, bad, nc)
    flag_nonfinite_vec(PHN, bad, nc)
    flag_nonfinite(PPN, bad, nc)
    return nis, acc, bad


@njit
def dukf_soa_work(g, C):
    """The work arrays of :func:`_dukf_step` for chunks of ``C`` runs (named in its unpacking)."""
    nx, nz, k, nth = sizes(g)
    Sx, Sp = int(g[G_NS]), int(g[G_NS2])
    m1 = (np.empty((nx, nx, C)), np.empty((nx, k, C)), np.empty((k, k, C)), np.empty((nx, nx, C)),
          np.empty((nx, k, C)), np.empty((k, nx, C)), np.empty((nx, k, C)), np.empty((nx, nx, C)),
          np.empty((nx, nx, C)), np.empty((k, k, C)), np.empty((nx, C)), np.empty((nx, nx, C)), np.empty((nz, C)),
          np.empty((nz, nz, C)), np.empty((nx, nz, C)), np.empty((nz, C)), np.empty((nz, C)), np.empty((nz, nz, C)),
          np.empty((nz, C)), np.empty((k, nz, C)), np.empty((nx, k, C)), np.empty((nz, k, C)), np.empty((nz, C)))
    m2 = (np.empty((nx, C)), np.empty((nx, nx, C)), np.empty((k, C)), np.empty((k, k, C)), np.empty((nx, k, C)),
          np.empty((nx, nz, C)), np.empty((k, nz, C)), np.empty(C), np.empty(C), np.empty(C), np.empty(C))
    pts = (np.empty((Sp, k, C)), np.empty((Sx + Sp, nx, C)), np.empty((Sx + Sp, nth, C)), np.empty((Sx + Sp, nx, C)),
           np.empty((Sx, nz, C)), np.empty((Sp, nz, C)), np.empty((4, C)), np.empty((SM.POINT_ROWS, C)))
    return m1, m2, pts, condition_work(nx, nz, C), condition_work(k, nz, C)


@njit(entry=True)
def dukf_soa_rows(b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo,
                  st):
    """The dual UKF's kernel across runs: the runs ``b0 .. b1 - 1`` in chunks of :data:`CHUNK` (the arguments of
    :func:`estimators.filters.dual.kernel.dukf_rows`)."""
    nx, nz, k, nth = sizes(g)
    nu = int(g[G_NU])
    W = int(g[G_W])
    nreq = int(g[G_NREQ])
    mc = g[int(g[G_OFF_MC]):int(g[G_OFF_MC]) + MC_LEN]
    gamma = g[G_GAMMA]
    cross = g[G_CROSS] != 0.0
    dt = mc[2]
    idx = est_index(g)
    C = min(CHUNK, max(b1 - b0, 1))
    o1, o2, o3, o4 = nx, nx + nx * nx, nx + nx * nx + k, nx + nx * nx + k + k * k
    Lb = o4 + nx * k
    F, I, CB = chunk_rows(sf_in, si_in, cst, C)
    X, P, PHI, PPHI, D = np.empty((nx, C)), np.empty((nx, nx, C)), np.empty((k, C)), np.empty((k, k, C)), \
        np.empty((nx, k, C))
    Q, R, thk = np.empty((nx, nx, C)), np.empty((nz, nz, C)), np.empty((nth, C))
    lo, hi = np.empty((k, C)), np.empty((k, C))
    U, Z, OBS, nmiss, on = np.empty((nu, C)), np.empty((nz, C)), np.empty((nz, C)), np.empty(C, np.int64), np.empty(C)
    MARG, DS = np.empty((nx, nx, C)), np.empty((nx, k, C))
    wk = dukf_soa_work(g, C)
    XN, PN, PHN, PPN, DN = wk[1][0], wk[1][1], wk[1][2], wk[1][3], wk[1][4]
    phi1 = np.empty(k)
    pstate = g[G_PINNOV_STATE] != 0.0
    ww = whiten_work(nz, C)
    EV, LD = ww[4], ww[5]
    joint = np.zeros(C)
    for b in range(b0, b1, C):
        nc = min(C, b1 - b)
        load_chunk(b, nc, sf_in, si_in, cst, F, I, CB)
        vec_to_soa(F, 0, X, nc)
        to_soa(F, o1, P, nc)
        vec_to_soa(F, o2, PHI, nc)
        to_soa(F, o3, PPHI, nc)
        to_soa(F, o4, D, nc)
        chunk_constants(CB, nx, nz, nth, k, Q, R, thk, lo, hi, nc)
        stop, code, run, ch = T, ST_OK, -1, 0
        for t in range(T):
            code, run, ch = chunk_inputs(us, zs, t, b, nc, U, Z, OBS, nmiss)
            if code != ST_OK:
                stop = t
                break
            for c in range(nc):
                on[c] = 1.0 if I[c, DI_PON] != 0 else 0.0
            nis, acc, bad = _dukf_step(g, mc, idx, U, Z, OBS, nmiss, on, F, Lb, X, P, PHI, PPHI, D, Q, R, thk, lo,
                                       hi, nc, wk)
            # the state filter's innovation whitened against the covariance its NIS used (S_x, or the joint
            # predictive S_x + H_p Pphi^- H_p^T where on with cross_covariance and param_innovation="state"): the
            # log-likelihood and the whiteness test (the per-run kernel's dual_row)
            for c in range(nc):
                joint[c] = 1.0 if (cross and pstate and on[c] != 0.0) else 0.0
            whiten_chunk(wk[0][15], wk[0][13], wk[0][17], joint, OBS, acc, bad, nc, ww)
            failed = False
            for c in range(nc):
                failed |= bad[c] != 0.0
            if failed:
                stop, code, run = t, ST_FALLBACK, -1
                break
            copy_vec(XN, X, nc)                 # the new belief
            copy_into(PN, P, nc)
            copy_into(DN, D, nc)
            copy_vec(PHN, PHI, nc)
            copy_into(PPN, PPHI, nc)
            pos = (pos0 + t) % W
            for c in range(nc):
                df = F[c, Lb:]
                for j in range(k):
                    df[j] = df[j] * gamma
                rel_max = 0.0
                if g[G_SWON] != 0.0:
                    for j in range(nreq):
                        rel_max = max(rel_max, math.sqrt(PPHI[j, j, c]))
                for j in range(k):
                    phi1[j] = PHI[j, c]
                health_step(g, df, I[c], pos, nis[c], nz - nmiss[c], acc[c] != 0.0, nmiss[c], phi1, rel_max, dt,
                            hfo, hio, hbo, t, b + c, EV[c], LD[c])
            if cross:      # the reported state covariance is the marginal P + D Pphi D^T
                add_sandwich(P, D, PPHI, DS, MARG, nc)
                symmetrize(MARG, nc)
                write_outputs(X, MARG, 0, PHI, PPHI, 0, t, b, nc, xo, Po, tho, thco)
            else:
                write_outputs(X, P, 0, PHI, PPHI, 0, t, b, nc, xo, Po, tho, thco)
        vec_from_soa(X, F, 0, nc)
        from_soa(P, F, o1, nc)
        vec_from_soa(PHI, F, o2, nc)
        from_soa(PPHI, F, o3, nc)
        from_soa(D, F, o4, nc)
        store_chunk(b, nc, F, I, sf_out, si_out)
        set_status(st, b, nc, stop, code, run, ch)
