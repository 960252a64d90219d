"""Compiled dual UKF and dual EKF (:class:`estimators.filters.dual.ukf.DualUKF` and
:class:`estimators.filters.dual.ekf.DualEKF` are the references): one run per call of a row function, over ``T``
steps, fused with the outlier gate, the health monitor and the estimate outputs. Each filter has its own entry point,
:func:`dukf_rows` and :func:`dekf_rows` (a run compiles only the filter it uses); both are the one driver
:func:`dual_rows` (inlined) with the filter's step, :func:`_dual_step` (UKF) or :func:`_dual_ekf_step` (EKF), and its
work arrays, :func:`dual_ukf_work` or :func:`dual_ekf_work`; the parameter prediction (:func:`_prepare`) is shared.

Belief row: ``[x (nx) | P (nx*nx) | phi (k) | Pphi (k*k) | D (nx*k)]`` (``P`` the conditional state covariance, ``D =
dx/dphi``). Options from ``g``: ``G_RECURRENT``, ``G_CROSS``, ``G_PINNOV_STATE`` (parameter innovation covariance
``S_x`` instead of ``R``), ``G_NREQ`` (the requested parameters; the considered ones do not count for the switch-off);
the UKF's also ``G_SCALE, G_NS, wm, wc`` the state sigma points, ``G_SCALE2, G_NS2, wm2, wc2`` the parameter sigma
points and ``G_REDRAW``.

Where the reference would take a rare path (a failed Cholesky or a covariance that is not positive definite: repaired;
an exactly singular innovation or parameter covariance: repaired, or ``LinAlgError``; non-finite numbers) the row
stops and the step is the reference's. The parameter filter is computed for every run, also for runs whose parameter
filter is off (their results are discarded, as in the reference, where they are computed whenever some run of the
batch is on); a failure there also stops the row. The steps work in the arrays of their work function (no allocation
per step).
"""

from __future__ import annotations

import math

import numpy as np

from ...kernels import model as M
from ...kernels._nb import njit
from ...kernels.common import (all_finite1, all_finite2, est_index, full_theta, load_row, row_constants, row_work,
                               run_inputs, sizes, store_row, thetas, write_estimate)
from ...kernels.health import gate_passes, health_step
from ...kernels.innovations import whiten
from ...kernels.layout import (G_CROSS, G_GAMMA, G_NREQ, G_NS, G_NS2, G_NU, G_OFF_MC, G_PINNOV_STATE, G_REDRAW,
                               G_SCALE, G_SCALE2, G_SWON, G_W, ST_FALLBACK)
from ...kernels.linalg import (add_sandwich, condition, condition_work, copy1, copy2, cross_covariance, innovation,
                               is_pd, joseph_into, lu_solve, mm, mm_bt, quad_form, sandwich_into, sigma_points,
                               symmetrize, unscented_transform)
from .kernel_head import dual_flags, dual_weights


@njit(inline="always")
def _dual_common_work(g):
    """The vectors and matrices both dual filters' steps use (their names: the unpacking at the top of
    :func:`_dual_step` and :func:`_dual_ekf_step`), the channel masks and the two Kalman conditionings' scratch."""
    nx, nz, k, nth = sizes(g)
    f1 = (np.empty(nx), np.empty(k), np.empty(nx), np.empty(nx), np.empty(nx), np.empty(k), np.empty(k),
          np.empty(nz), np.empty(nz), np.empty(nz), np.empty(nz), np.empty(nz), np.empty(nth), np.empty(nth))
    f2 = (np.empty((nx, nx)), np.empty((k, k)), np.empty((nx, k)), np.empty((nx, nx)), np.empty((nx, k)),
          np.empty((k, k)), np.empty((nx, nx)), np.empty((nx, nx)), np.empty((nz, nz)), np.empty((nx, nz)),
          np.empty((nx, nz)), np.empty((nz, nz)), np.empty((k, nz)), np.empty((k, k)), np.empty((k, nz)),
          np.empty((nx, k)), np.empty((nz, k)), np.empty((k, nx)), np.empty((k, k)), np.empty((nx, nx)),
          np.empty((nx, nx)), np.empty((k, k)), np.empty((k, k)), np.empty((nx, k)))
    return (f1, f2, np.empty(nz, dtype=np.bool_), np.empty(nz, dtype=np.bool_), condition_work(nx, nz),
            condition_work(k, nz))


@njit(inline="always")
def dual_ukf_work(g):
    """Scratch arrays of one run of :func:`_dual_step` (reused over the runs of a chunk): the common ones and the
    sigma points."""
    nx, nz, k, nth = sizes(g)
    Sx, Sp = int(g[G_NS]), int(g[G_NS2])
    pts = (np.empty((Sx, nx)), np.empty((Sp, k)), np.empty((Sx, nx)), np.empty((Sp, nx)), np.empty((Sx, nz)),
           np.empty((Sp, nz)), (np.empty((Sx + Sp, nx)), np.empty((Sx + Sp, nth)), np.empty((Sx + Sp, nx)),
                                np.empty((M.FW_POINT_ROWS, Sx + Sp))))
    return _dual_common_work(g), pts


@njit(inline="always")
def dual_ekf_work(g):
    """Scratch arrays of one run of :func:`_dual_ekf_step`: the common ones, its own matrices and the model
    Jacobian's (``M.jac_work``)."""
    nx, nz, k, nth = sizes(g)
    e2 = (np.empty((nx, nx)), np.empty((nx, nx)), np.empty((nx, nth)), np.empty((nz, nx)), np.empty((nz, nth)),
          np.empty((nx, k)), np.empty((nz, k)), np.empty((nx, k)), np.empty((nx, nx)), np.empty((nx, nx)),
          np.empty((nx, nz)), np.empty((k, k)), np.empty((k, k)), np.empty((k, nz)))
    return _dual_common_work(g), (e2, M.jac_work(nx, nth))


@njit(inline="always")
def _prepare(g, on, P, D, Pphi, qp, P_prev, Dp, Pphi_pred, RHS, Mk, Mx, DS, DPD):
    """:meth:`estimators.filters.dual.base.DualFilterBase._prepare` of one run: where the parameter filter is off (``on``
    False) and the cross covariance is kept, ``D Pphi D^T`` is absorbed into ``P`` and ``D`` reset (in place);
    then the random walk ``Pphi^- = Pphi + diag(qp)`` and the conditional state belief given ``phi^-``:
    ``P' (nx, nx)`` into ``P_prev``, ``D' (nx, k)`` into ``Dp``, ``Pphi^- (k, k)`` into ``Pphi_pred``.
    ``RHS (k, nx)``, ``Mk (k, k)``, ``Mx, DPD (nx, nx)``, ``DS (nx, k)`` scratch. False: ``Pphi^-`` is exactly
    singular (``LinAlgError`` in the reference)."""
    nx, k = P.shape[0], Pphi.shape[0]
    cross = g[G_CROSS] != 0.0
    if cross and not on:
        nonzero = False
        for i in range(nx):
            for j in range(k):
                if D[i, j] != 0.0:
                    nonzero = True
        if nonzero:            # absorb D Pphi D^T into P; the parameters are known from now on
            add_sandwich(P, D, Pphi, DS, DPD)
            symmetrize(DPD)
            copy2(P, DPD)
            D[:, :] = 0.0
    for i in range(k):
        for j in range(k):
            Pphi_pred[i, j] = Pphi[i, j]
        Pphi_pred[i, i] = Pphi[i, i] + (qp[i] if on else 0.0)
    if cross:
        # D' = D Pphi (Pphi^-)^-1: solve Pphi^- D'^T = Pphi D^T; P' = P + sym((D' diag(qp)) D^T)
        mm_bt(Pphi, D, RHS)
        if not lu_solve(Pphi_pred, RHS, Mk):
            return False
        for i in range(nx):
            for j in range(k):
                Dp[i, j] = RHS[j, i]
        for i in range(nx):
            for j in range(nx):
                acc = 0.0
                for l in range(k):
                    acc += Dp[i, l] * (qp[l] if on else 0.0) * D[j, l]
                Mx[i, j] = acc
        symmetrize(Mx)
        for i in range(nx):
            for j in range(nx):
                P_prev[i, j] = P[i, j] + Mx[i, j]
    else:
        copy2(P_prev, P)
        copy2(Dp, D)
    return True


@njit
def _point_cross(Y, sp, phi, Wc, out):
    """``out (n, k) = sum_i Wc_i (Y_i - Y_0)(sp_i - phi)^T``: the cross covariance of the parameter points ``sp
    (Sp, k)`` (mean ``phi``) and what they produced, ``Y (Sp, n)`` (centred on the central point's)."""
    for a in range(Y.shape[1]):
        for j in range(sp.shape[1]):
            acc = 0.0
            for i in range(sp.shape[0]):
                acc += (Y[i, a] - Y[0, a]) * ((sp[i, j] - phi[j]) * Wc[i])
            out[a, j] = acc


@njit(inline="always")
def _condition_both(x, P, y, S, C, phi, Pphi, Sp, Cp, obs, x_new, P_new, K, phi_new, Pphi_new, Kp, cwx, cwp):
    """The dual EKF's two conditionings on the channels ``obs``, the state's (``S``, ``C``) then the parameters'
    (``Sp``, ``Cp``): ``(ok, nis, nis of the parameters' predictive covariance)``; ``ok`` False where a (masked)
    innovation covariance is exactly singular."""
    ok, nis = condition(x, P, y, S, C, obs, x_new, P_new, K, cwx)
    if not ok:
        return False, 0.0, 0.0
    ok, nis_joint = condition(phi, Pphi, y, Sp, Cp, obs, phi_new, Pphi_new, Kp, cwp)
    return ok, nis, nis_joint


@njit(inline="always")
def _gate(g, nis, obs, used):
    """The outlier gate on the NIS of the observed channels ``obs``: whether the step is accepted; ``used`` the
    channels conditioned on (none where rejected)."""
    dof = 0
    for j in range(obs.shape[0]):
        dof += 1 if obs[j] else 0
    accepted = gate_passes(g, nis, dof)
    for j in range(obs.shape[0]):
        used[j] = obs[j] and accepted
    return accepted


@njit(inline="always")
def _clip_and_reanchor(phi_new, phi, lo, hi, D, x_new, reanchor):
    """The parameter update's end: ``phi_new`` clipped to ``[lo, hi]``; with ``reanchor`` the conditional state mean
    moved with it, ``x_new += D (phi_new - phi)`` (the cross covariance kept)."""
    for j in range(phi_new.shape[0]):
        phi_new[j] = min(max(phi_new[j], lo[j]), hi[j])
    if reanchor:
        for a in range(x_new.shape[0]):
            acc = 0.0
            for j in range(phi_new.shape[0]):
                acc += (phi_new[j] - phi[j]) * D[a, j]
            x_new[a] += acc


@njit(inline="always")
def _dual_step(g, mc, idx, u, z, obs, on, x, P, phi, Pphi, D, qp, Q, R, thk, lo, hi, wk):
    """One dual UKF step of one run in place (``x, P, phi, Pphi, D`` the belief). Returns ``(ok, nis, accepted)``;
    ``ok`` False: the reference must do this step (the belief is then partly overwritten: the caller keeps a copy)."""
    nx, nz, k, nth = sizes(g)
    Sx, Sp, Wm, Wc, Wm2, Wc2 = dual_weights(g)
    recurrent, cross, pstate = dual_flags(g)
    (f1, f2, used, none, cwx, cwp), pts = wk
    xo, phi_new, x_pred, x_new, xin, dphi, _k1, zo, zhat, y, zhat_p, yp, th, theta = f1
    (P_prev, Pphi_pred, Dp, P_pred, _xk, Pphi_new, Ax, Lx, S, C, Ks, Spz, Cp, Ak, Kp, Cx_, Cz_, RHS, Mk, Mx,
     DPD, Lk, _kk, Dn) = f2
    sx, sp, sf, xp_p, zs, zpp, (X, TH, XO, pw) = pts
    # 1. parameter prediction and the conditional state belief given the random-walked parameters
    if not _prepare(g, on, P, D, Pphi, qp, P_prev, Dp, Pphi_pred, RHS, Mk, Mx, Dn, DPD):
        return False, 0.0, True
    if not sigma_points(phi, Pphi_pred, g[G_SCALE2], sp, Ak, Lk):
        return False, 0.0, True
    full_theta(thk, idx, phi, theta)
    # 2. state sigma points; the state points (mean theta) and the parameter points through the model
    if not sigma_points(x, P_prev, g[G_SCALE], sx, Ax, Lx):
        return False, 0.0, True
    # the state points (at theta) and the parameter points (each at its own theta) through the model in one call
    for i in range(Sx):
        for j in range(nx):
            X[i, j] = sx[i, j]
        for j in range(nth):
            TH[i, j] = theta[j]
    for i in range(Sp):
        for j in range(k):
            dphi[j] = sp[i, j] - phi[j]
        for a in range(nx):
            acc = x[a]
            if recurrent:      # the previous state each parameter sigma point would have produced
                for j in range(k):
                    acc += dphi[j] * Dp[a, j]
            X[Sx + i, a] = acc
    thetas(thk, idx, sp, 0, TH[Sx:])
    M.step_points(X, u, TH, mc, XO, pw)
    for i in range(Sx):
        for j in range(nx):
            sf[i, j] = XO[i, j]
    for i in range(Sp):
        for j in range(nx):
            xp_p[i, j] = XO[Sx + i, j]
    M.measure_points(XO, Sx, u, TH, mc, zpp)
    unscented_transform(sf, Wm, Wc, x_pred, P_pred)
    for i in range(nx):
        for j in range(nx):
            P_pred[i, j] += Q[i, j]
    if g[G_REDRAW] != 0.0:
        if not sigma_points(x_pred, P_pred, g[G_SCALE], sf, Ax, Lx):
            return False, 0.0, True
    M.measure_points(sf, 0, u, TH, mc, zs)      # TH[:Sx]: theta
    unscented_transform(zs, Wm, Wc, zhat, S)
    innovation(z, zhat, S, R, y)
    cross_covariance(sf, x_pred, zs, zhat, Wc, C)
    ok, nis = condition(x_pred, P_pred, y, S, C, obs, x_new, P_prev, Ks, cwx)     # P_prev: the posterior now
    if not ok:
        return False, 0.0, True
    # the parameter filter's predicted measurement and innovation covariance (S_x or R as noise)
    unscented_transform(zpp, Wm2, Wc2, zhat_p, Spz)
    innovation(z, zhat_p, Spz, S if pstate else R, yp)
    if on and cross and pstate:    # NIS against the joint predictive covariance S_x + H_p Pphi^- H_p^T
        nis = quad_form(y, Spz, obs)
    accepted = _gate(g, nis, obs, used)
    if not accepted:   # rejected: prediction only (conditioned on nothing)
        for j in range(nz):
            none[j] = False
        ok, _ = condition(x_pred, P_pred, y, S, C, none, x_new, P_prev, Ks, cwx)
        if not ok:
            return False, 0.0, True
    symmetrize(P_prev)
    # 3. parameter update
    cross_covariance(sp, phi, zpp, zhat_p, Wc2, Cp)
    ok, _ = condition(phi, Pphi_pred, yp, Spz, Cp, used, phi_new, Pphi_new, Kp, cwp)
    if not ok:
        return False, 0.0, True
    symmetrize(Pphi_new)
    fin = True
    if recurrent:
        # D^- = Cov(X, phi) Pphi^-1, D^+ = D^- - K_x Cov(Z, phi) Pphi^-1 (statistical linearisation)
        _point_cross(xp_p, sp, phi, Wc2, Cx_)
        _point_cross(zpp, sp, phi, Wc2, Cz_)
        for j in range(k):
            for a in range(nx):
                acc = 0.0
                for i in range(nz):
                    acc += Ks[a, i] * Cz_[i, j]
                RHS[j, a] = Cx_[a, j] - acc
        if not lu_solve(Pphi_pred, RHS, Mk):
            return False, 0.0, True
        for a in range(nx):
            for j in range(k):
                Dn[a, j] = RHS[j, a]
                if not math.isfinite(RHS[j, a]):
                    fin = False
    if on:
        _clip_and_reanchor(phi_new, phi, lo, hi, Dn, x_new, recurrent and fin and cross)
        if recurrent and fin:
            copy2(D, Dn)
        copy1(phi, phi_new)
        copy2(Pphi, Pphi_new)
    copy1(x, x_new)
    copy2(P, P_prev)
    return True, nis, accepted


@njit(inline="always")
def _dual_ekf_step(g, mc, idx, u, z, obs, on, x, P, phi, Pphi, D, qp, Q, R, thk, lo, hi, wk):
    """One dual EKF step of one run in place (:meth:`estimators.filters.dual.ekf.DualEKF._dual_step`; ``x (nx,)``,
    ``P (nx, nx)``, ``phi (k,)``, ``Pphi (k, k)``, ``D (nx, k)`` the belief, ``z (nz,)`` with the missing
    channels 0 and ``obs (nz,)`` the observed ones, ``on`` the parameter filter runs). Returns
    ``(ok, nis, accepted)``; ``ok`` False: the reference must do this step (where it would repair a
    covariance, meet a singular one or non-finite numbers; the belief is then partly overwritten: the caller
    keeps a copy)."""
    nx, nz, k, nth = sizes(g)
    recurrent, cross, pstate = dual_flags(g)
    (f1, f2, used, none, cwx, cwp), ew = wk
    # the dual filters' vectors and matrices are _dual_step's (there Ks = K, Spz = Sp, Dn = D_new, _xk = DS)
    _xo, phi_new, x_pred, x_new, _xin, _dphi, _k1, _zo, zhat, y, _zp, _yp, _th, theta = f1
    (P_prev, Pphi_pred, Dp, P_pred, DS, Pphi_new, _Ax, Lx, S, C, K, Sp, Cp, _Ak, Kp, _Cx, _Cz, RHS, Mk, Mx,
     DPD, Lk, _kk, D_new) = f2
    (P_new, F, G, Hx, Ht, D_pred, Hp, KHp, IKH, AP, KR, IKHp, APp, KRp), jw = ew
    # 1. parameter prediction and the conditional state belief given the random-walked parameters
    if not _prepare(g, on, P, D, Pphi, qp, P_prev, Dp, Pphi_pred, RHS, Mk, Mx, DS, DPD):
        return False, 0.0, True
    full_theta(thk, idx, phi, theta)
    # 2. state EKF: x^- = f(x, u, theta), P^- = sym(F P' F^T + Q) (the reference repairs it where not PD)
    M.step_jac_into(x, u, theta, mc, x_pred, F, G, jw)
    sandwich_into(F, P_prev, AP, P_pred)
    for i in range(nx):
        for j in range(nx):
            P_pred[i, j] += Q[i, j]
    symmetrize(P_pred)
    if not (all_finite2(P_pred) and is_pd(P_pred, Lx)):
        return False, 0.0, True
    M.measure_jac_into(x_pred, u, theta, mc, zhat, Hx, Ht, jw[2][0], jw[3][0], jw[4][0])
    # D^- = F D' + (df/dtheta) diag(theta) (recurrent; else the one-step derivative alone),
    # H_p = d z_hat / d phi = H_x D^- + (dh/dtheta) diag(theta)
    if recurrent:
        mm(F, Dp, D_pred)
    else:
        D_pred[:, :] = 0.0
    for i in range(nx):
        for j in range(k):
            D_pred[i, j] += G[i, idx[j]] * theta[idx[j]]
    mm(Hx, D_pred, Hp)
    for i in range(nz):
        for j in range(k):
            Hp[i, j] += Ht[i, idx[j]] * theta[idx[j]]
    # innovation covariances: S = H_x P^- H_x^T + R, Sp = H_p Pphi^- H_p^T + (S or R)
    mm_bt(P_pred, Hx, C)
    mm(Hx, C, S)
    innovation(z, zhat, S, R, y)
    noise = S if pstate else R
    mm_bt(Pphi_pred, Hp, Cp)
    mm(Hp, Cp, Sp)
    for i in range(nz):
        for j in range(nz):
            Sp[i, j] += noise[i, j]
    if not all_finite2(Sp):
        return False, 0.0, True
    # both updates on the observed channels (P_new, Pphi_new: scratch here, the Joseph form follows)
    ok, nis, nis_joint = _condition_both(x_pred, P_pred, y, S, C, phi, Pphi_pred, Sp, Cp, obs, x_new, P_new, K,
                                         phi_new, Pphi_new, Kp, cwx, cwp)
    if not ok:
        return False, 0.0, True
    if on and cross and pstate:    # NIS against the joint predictive covariance Sp = S + H_p Pphi^- H_p^T
        nis = nis_joint
    accepted = _gate(g, nis, obs, used)
    if not accepted:   # rejected: prediction only (both filters conditioned on nothing)
        for j in range(nz):
            none[j] = False
        ok, _, _ = _condition_both(x_pred, P_pred, y, S, C, phi, Pphi_pred, Sp, Cp, none, x_new, P_new, K, phi_new,
                                   Pphi_new, Kp, cwx, cwp)
        if not ok:
            return False, 0.0, True
    # Joseph-form covariances (the reference repairs them where not PD), D^+ = D^- - K_x H_p
    joseph_into(P_pred, K, Hx, R, P_new, IKH, AP, KR)
    if not (all_finite2(P_new) and is_pd(P_new, Lx)):
        return False, 0.0, True
    mm(K, Hp, KHp)
    for i in range(nx):
        for j in range(k):
            D_new[i, j] = D_pred[i, j] - KHp[i, j]
    joseph_into(Pphi_pred, Kp, Hp, noise, Pphi_new, IKHp, APp, KRp)
    if not (all_finite2(Pphi_new) and is_pd(Pphi_new, Lk) and all_finite1(phi_new) and all_finite2(D_new)):
        return False, 0.0, True
    # 3. the parameter update; the state re-anchored at the new parameter mean (cross covariance kept)
    if on:
        _clip_and_reanchor(phi_new, phi, lo, hi, D_new, x_new, cross)
        copy1(phi, phi_new)
        copy2(Pphi, Pphi_new)
    if recurrent:
        if on or not cross:
            copy2(D, D_new)
        else:
            D[:, :] = 0.0
    copy1(x, x_new)
    copy2(P, P_new)
    return True, nis, accepted


@njit(entry=True)
def dukf_rows(b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo, st):
    """The dual UKF's kernel: :func:`dual_rows` with :func:`_dual_step`."""
    dual_rows(_dual_step, dual_ukf_work, b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho,
              thco, hfo, hio, hbo, st)


@njit(entry=True)
def dekf_rows(b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo, st):
    """The dual EKF's kernel: :func:`dual_rows` with :func:`_dual_ekf_step`."""
    dual_rows(_dual_ekf_step, dual_ekf_work, b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po,
              tho, thco, hfo, hio, hbo, st)


# inlined into each filter's entry point (numba IR), which then compiles the one step it passes
@njit(inline="always")
def dual_rows(step, work, b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio,
              hbo, st):
    """Runs ``b0 .. b1 - 1`` of the dual filter whose step is ``step`` (scratch from ``work(g)``; one workspace for all
    the runs), called over all runs or, from ``PARALLEL_MIN_BATCH`` runs on, on chunks of runs in threads
    (``CompiledMixin._run_kernel``)."""
    nx, nz, k, nth = sizes(g)
    wk = work(g)
    idx = est_index(g)
    rw = row_work(sf_in, si_in, cst)
    dw = (np.empty(sf_in.shape[1]), np.empty(nz, dtype=np.bool_), np.empty(nz), np.empty((nx, k)), np.empty((nx, nx)),
          np.empty(int(g[G_NU])), np.empty(nz), np.empty(nz), np.empty((nz, nz)))
    for b in range(b0, b1):
        dual_row(step, b, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo, st,
                 wk, idx, rw, dw)


@njit(inline="always")
def dual_row(step, b, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo, st, wk,
             idx, rw, dw):
    """Run ``b`` over the steps of ``us (T, B, nu)``, ``zs (T, B, nz)``: input check, missing-channel mask, the filter's
    ``step``, health, the estimate's outputs (``xo (T, B, nx)``, ``Po (T, B, nx, nx)``, ``tho (T, B, k)``, ``thco (T,
    B, k, k)``, ``hfo``, ``hio``, ``hbo (T, 6 | 5 | 5, B)``); the state rows ``sf_in, si_in`` -> ``sf_out, si_out``.
    Stops at a bad input or where the step needs the reference, with the belief of the last step done; ``st[b] =
    (steps done, ST_* code, channel)``. ``dw``: the driver's scratch (belief copy, mask, masked z, ``D Pphi``, the
    marginal covariance, ``u``, ``z``)."""
    nx, nz, k, nth = sizes(g)
    o1, o2, o3, o4 = nx, nx + nx * nx, nx + nx * nx + k, nx + nx * nx + k + k * k
    Lb = o4 + nx * k
    W = int(g[G_W])
    nreq = int(g[G_NREQ])
    mc = g[int(g[G_OFF_MC]):int(g[G_OFF_MC]) + M.MC_LEN]
    gamma = g[G_GAMMA]
    cross = g[G_CROSS] != 0.0
    dt = mc[2]
    row, di, cb = load_row(b, sf_in, si_in, cst, rw)
    Q, R, thk, lo, hi = row_constants(g, cb)
    keep, obs, zz, DP, marg, u, z, ev, Lz = dw
    pstate = g[G_PINNOV_STATE] != 0.0
    # the innovation and the covariance the NIS is computed against (the filters' work arrays y, S, Sp)
    y_in, S_x, S_joint = wk[0][0][9], wk[0][1][8], wk[0][1][11]
    bel = row[:Lb]
    keep = keep[:Lb]
    x = bel[:o1]
    P = bel[o1:o2].reshape((nx, nx))
    phi = bel[o2:o3]
    Pphi = bel[o3:o4].reshape((k, k))
    D = bel[o4:Lb].reshape((nx, k))
    df = row[Lb:]
    stop, stop_code, stop_ch = T, 0, 0
    for t in range(T):
        code, ch, nmiss, on = run_inputs(us, zs, t, b, u, z, obs, zz, di)
        if code != 0:
            stop, stop_code, stop_ch = t, code, ch
            break
        copy1(keep, bel)
        ok, nis, accepted = step(g, mc, idx, u, zz, obs, on, x, P, phi, Pphi, D, df[:k], Q, R, thk, lo, hi, wk)
        logdet = 0.0
        if ok:     # the innovation's whitening (a non-PD covariance: the reference's repair)
            ok, logdet, _d = whiten(y_in, S_joint if (on and cross and pstate) else S_x, obs, accepted, Lz, ev)
        if ok:     # Estimator._belief_finite: a sum is finite iff all its terms are
            tot = nis
            for i in range(Lb):
                tot += bel[i]
            ok = math.isfinite(tot)
        if not ok:
            copy1(bel, keep)
            stop, stop_code, stop_ch = t, ST_FALLBACK, 0
            break
        for j in range(k):
            df[j] = df[j] * gamma
        rel_max = 0.0
        if g[G_SWON] != 0.0:
            for j in range(nreq):
                rel_max = max(rel_max, math.sqrt(Pphi[j, j]))
        dof = nz - nmiss
        health_step(g, df, di, (pos0 + t) % W, nis, dof, accepted, nmiss, phi, rel_max, dt, hfo, hio, hbo, t, b, ev,
                    logdet)
        if cross:      # the reported state covariance is the marginal P + D Pphi D^T
            add_sandwich(P, D, Pphi, DP, marg)
            symmetrize(marg)
            write_estimate(x, marg, phi, Pphi, t, b, xo, Po, tho, thco)
        else:
            write_estimate(x, P, phi, Pphi, t, b, xo, Po, tho, thco)
    store_row(b, row, di, sf_out, si_out)
    st[b, 0], st[b, 1], st[b, 2] = stop, stop_code, stop_ch
