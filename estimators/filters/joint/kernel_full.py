"""Compiled joint UKF and joint EKF of the full parameter layout and of the latent input (:mod:`estimators.filters.joint.filters` is
the reference), one run per call of a row function, fused with the outlier gate, the health monitor and the estimate
outputs as :mod:`estimators.filters.joint.kernel` (the classic kernel, which this module leaves as it is: a run of the
classic layout compiles neither this kernel nor :mod:`estimators.kernels.model_full`).

What it adds to the classic kernel:

* the four-wheel model of the full layout (``[lf, lr, m, Cx, Cy, CA, J, mu, b_r, b_ay, b_delta]``) with linear or
  Magic-Formula tyres (:mod:`estimators.kernels.model_full`), every sigma point with its own parameters and input;
* parameters in their own space (``exp`` for a positive parameter, the identity for a signed offset; the
  switch-off counts the requested log parameters only, as :meth:`estimators.core.base.Estimator._reference_step`);
* the latent input (:mod:`estimators.filters.joint.latent`): ``[u (nl), du (nl)]`` of the noisy channels in the
  augmented state, the measured input a linear measurement conditioned on first (its log-likelihood added to the
  readings'), the model stepping and measuring with each point's latent input, the integrated random walk after
  the update (the input of this step reported, kept in the belief row).

Belief row: ``[a (n) | Pa (n*n) | u_now (nl) | u_std (nl)]``, ``a = [x, phi, lat]``, ``n = nx + k + 2 nl``. The
constant row after the classic kernel's ``[Q | R | theta_known | phi_lo | phi_hi]``: ``[tyre | nl | log (k) |
ch (nl) | var (nl) | Q_lat (2nl * 2nl)]`` (:meth:`estimators.filters.joint.filters._CompiledJoint._cst_extra`).
Batches: from B = 4 the joint UKF without a latent input runs across runs
(:mod:`estimators.filters.joint.kernel_soa_full`); with a latent input (and the joint EKF) this kernel runs at every
batch size (rows on threads).
"""

from __future__ import annotations

import math

import numpy as np

from ...kernels import model_full as MF
from ...kernels._nb import njit
from ...kernels.common import (all_finite1, est_index, load_row, row_constants, row_work, sizes, step_inputs,
                               store_row, write_estimate)
from ...kernels.health import LOG_2PI, health_step
from ...kernels.innovations import whiten
from ...kernels.layout import (DI_PON, G_GAMMA, G_NREQ, G_NS, G_NU, G_OFF_MC, G_OFF_WC, G_OFF_WM, G_SCALE, G_SWON, G_W,
                               ST_FALLBACK)
from ...kernels.linalg import (cholesky, condition, condition_work, copy1, copy2, cross_covariance, is_pd, joseph, mm,
                               mm_bt, sandwich_into, sigma_points, symmetrize, unscented_transform)
from ...kernels.model import MC_LEN
from .kernel import FROZEN_VAR, _gated


@njit(inline="always")
def _extra_offset(g):
    """Where the constant row's full-layout part starts."""
    nx, nz, k, nth = sizes(g)
    return nx * nx + nz * nz + nth + 2 * k


@njit(inline="always")
def point_thetas(thk, idx, logm, A, off, TH):
    """``TH[i]`` = the full theta of the filter-space parameters ``A[i, off:off + k]`` (``exp`` where ``logm``)."""
    for i in range(A.shape[0]):
        for j in range(thk.shape[0]):
            TH[i, j] = thk[j]
        for j in range(idx.shape[0]):
            v = A[i, off + j]
            TH[i, idx[j]] = np.exp(v) if logm[j] != 0.0 else v


@njit(inline="always")
def point_inputs(u, A, i0, ch, UP):
    """``UP[i]`` = ``u`` with the noisy channels ``ch`` replaced by the latent input ``A[i, i0:i0 + nl]``
    (:func:`estimators.filters.joint.latent.true_input`)."""
    nu = u.shape[0]
    for i in range(A.shape[0]):
        for j in range(nu):
            UP[i, j] = u[j]
        for j in range(ch.shape[0]):
            UP[i, int(ch[j])] = A[i, i0 + j]


@njit(inline="always")
def input_update(a, Pa, u, ch, var, i0, yl, Sl, Cl, Ll, el, a2, P2, Kl, obsl, cwl):
    """:func:`estimators.filters.joint.latent.input_update` of one run in place on ``a``, ``Pa``. Returns ``(ok,
    log-likelihood increment)``; ``ok`` False where the input's innovation covariance is not positive definite (the
    reference raises there)."""
    n = a.shape[0]
    nl = ch.shape[0]
    for i in range(nl):
        yl[i] = u[int(ch[i])] - a[i0 + i]
        for j in range(nl):
            Sl[i, j] = Pa[i0 + i, i0 + j] + (var[i] if i == j else 0.0)
        obsl[i] = True
    for r in range(n):
        for j in range(nl):
            Cl[r, j] = Pa[r, i0 + j]
    if not cholesky(Sl, Ll):
        return False, 0.0
    ok, _ = condition(a, Pa, yl, Sl, Cl, obsl, a2, P2, Kl, cwl)
    if not ok:
        return False, 0.0
    copy1(a, a2)
    copy2(Pa, P2)
    symmetrize(Pa)
    q = 0.0
    ld = 0.0
    for i in range(nl):
        v = yl[i]
        for j in range(i):
            v -= Ll[i, j] * el[j]
        el[i] = v / Ll[i, i]
        q += el[i] * el[i]
        ld += math.log(Ll[i, i])
    return True, -0.5 * (q + 2.0 * ld + nl * LOG_2PI)


@njit(inline="always")
def latent_transition(a, Pa, Ql, i0, nl):
    """:func:`estimators.filters.joint.latent.latent_transition` in place: ``u <- u + du``, ``Pa <- F Pa F^T + Q``."""
    n = a.shape[0]
    for j in range(nl):
        a[i0 + j] = a[i0 + j] + a[i0 + nl + j]
    for j in range(nl):           # rows: (F Pa)[u_j] = Pa[u_j] + Pa[du_j]
        for c in range(n):
            Pa[i0 + j, c] = Pa[i0 + j, c] + Pa[i0 + nl + j, c]
    for j in range(nl):           # columns: (F Pa F^T)[:, u_j] = (F Pa)[:, u_j] + (F Pa)[:, du_j]
        for r in range(n):
            Pa[r, i0 + j] = Pa[r, i0 + j] + Pa[r, i0 + nl + j]
    for i in range(2 * nl):
        for j in range(2 * nl):
            Pa[i0 + i, i0 + j] += Ql[i, j]


@njit(inline="always")
def _ukf(g, mc, tyre, idx, logm, ch, i0, u, z, obs, a, Pa0, Qa, R, thk, nx, k, a_new, Pa_new, cw, uw):
    """Joint UKF predict + gated update of one run (:func:`estimators.filters.joint.kernel._ukf` with each point's
    input and the full-layout model). Returns ``(ok, nis, accepted)``."""
    n = a.shape[0]
    nz = z.shape[0]
    S = int(g[G_NS])
    Wm = g[int(g[G_OFF_WM]):int(g[G_OFF_WM]) + S]
    Wc = g[int(g[G_OFF_WC]):int(g[G_OFF_WC]) + S]
    scale = g[G_SCALE]
    sa, sf, a_pred, P_pred, zs, zhat, Sz, C, K, A, L, y, TH, UP, pw = uw
    if not sigma_points(a, Pa0, scale, sa, A, L):
        return False, 0.0, True
    point_thetas(thk, idx, logm, sa, nx, TH)
    point_inputs(u, sa, i0, ch, UP)
    MF.step_points(sa, UP, TH, tyre, mc, sf, pw)      # the states: the first nx columns
    for i in range(S):
        for j in range(nx, n):
            sf[i, j] = sa[i, j]
    unscented_transform(sf, Wm, Wc, a_pred, P_pred)
    for i in range(n):
        for j in range(n):
            P_pred[i, j] += Qa[i, j]
    if not sigma_points(a_pred, P_pred, scale, sf, A, L):
        return False, 0.0, True
    point_thetas(thk, idx, logm, sf, nx, TH)
    point_inputs(u, sf, i0, ch, UP)
    MF.measure_points(sf, UP, TH, tyre, mc, zs)
    unscented_transform(zs, Wm, Wc, zhat, Sz)
    for i in range(nz):
        y[i] = z[i] - zhat[i]
        for j in range(nz):
            Sz[i, j] += R[i, j]
    cross_covariance(sf, a_pred, zs, zhat, Wc, C)
    return _gated(g, a_pred, P_pred, y, Sz, C, obs, a_new, Pa_new, K, cw)


@njit(inline="always")
def _ekf(g, mc, tyre, idx, logm, ch, i0, u, z, obs, a, Pa0, Qa, R, thk, nx, k, a_new, Pa_new, cw, ew):
    """Joint EKF predict + gated update (Joseph form) of one run (:func:`estimators.filters.joint.kernel._ekf` with the
    full-layout model's exact Jacobians, :func:`estimators.kernels.model_full.step_jac` / ``measure_jac``, and the
    latent input's columns). Returns ``(ok, nis, accepted)``."""
    n = a.shape[0]
    nz = z.shape[0]
    nl = ch.shape[0]
    th, ut, x_pred, F, G, Gu, Fa, a_pred, P_pred, AP, Lp, zh, Hx, Ht, Hu, H, C, Sz, K, y, jw, (f, A, Bt, Bu) = ew
    for i in range(thk.shape[0]):
        th[i] = thk[i]
    for j in range(k):
        v = a[nx + j]
        th[idx[j]] = np.exp(v) if logm[j] != 0.0 else v
    for j in range(u.shape[0]):
        ut[j] = u[j]
    for j in range(nl):
        ut[int(ch[j])] = a[i0 + j]
    MF.step_jac(a[:nx], ut, th, tyre, mc, x_pred, F, G, Gu, jw)
    Fa[:, :] = 0.0
    for i in range(nx):
        for j in range(nx):
            Fa[i, j] = F[i, j]
    for j in range(k):
        d = th[idx[j]] if logm[j] != 0.0 else 1.0        # dtheta/dphi
        for i in range(nx):
            Fa[i, nx + j] = G[i, idx[j]] * d
    for j in range(nx, n):
        Fa[j, j] = 1.0
    for j in range(nl):          # dx'/du of the latent input (its rate enters through u's transition, later)
        for i in range(nx):
            Fa[i, i0 + j] = Gu[i, int(ch[j])]
    for i in range(nx):
        a_pred[i] = x_pred[i]
    for j in range(nx, n):
        a_pred[j] = a[j]
    sandwich_into(Fa, Pa0, AP, P_pred)
    for i in range(n):
        for j in range(n):
            P_pred[i, j] += Qa[i, j]
    symmetrize(P_pred)
    if not all_finite1(P_pred.ravel()) or not is_pd(P_pred, Lp):
        return False, 0.0, True
    MF.measure_jac(x_pred, ut, th, tyre, mc, zh, Hx, Ht, Hu, f, A, Bt, Bu)
    H[:, :] = 0.0
    for i in range(nz):
        for j in range(nx):
            H[i, j] = Hx[i, j]
        for j in range(k):
            H[i, nx + j] = Ht[i, idx[j]] * (th[idx[j]] if logm[j] != 0.0 else 1.0)
        for j in range(nl):
            H[i, i0 + j] = Hu[i, int(ch[j])]
    mm_bt(P_pred, H, C)
    mm(H, C, Sz)
    for i in range(nz):
        y[i] = z[i] - zh[i]
        for j in range(nz):
            Sz[i, j] += R[i, j]
    ok, nis, accepted = _gated(g, a_pred, P_pred, y, Sz, C, obs, a_new, Pa_new, K, cw)
    if not ok:
        return False, 0.0, True
    joseph(P_pred, K, H, R, Pa_new)
    return True, nis, accepted


@njit(inline="always")
def _ukf_work(S, n, nz, nth, nu):
    return (np.empty((S, n)), np.empty((S, n)), np.empty(n), np.empty((n, n)), np.empty((S, nz)), np.empty(nz),
            np.empty((nz, nz)), np.empty((n, nz)), np.empty((n, nz)), np.empty((n, n)), np.empty((n, n)), np.empty(nz),
            np.empty((S, nth)), np.empty((S, nu)), np.empty((MF.POINT_ROWS, S)))


@njit(inline="always")
def _ekf_work(S, n, nz, nth, nu):
    return (np.empty(nth), np.empty(nu), np.empty(3), np.empty((3, 3)), np.empty((3, nth)), np.empty((3, 5)),
            np.empty((n, n)), np.empty(n), np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty(nz),
            np.empty((nz, 3)), np.empty((nz, nth)), np.empty((nz, 5)), np.empty((nz, n)), np.empty((n, nz)),
            np.empty((nz, nz)), np.empty((n, nz)), np.empty(nz), MF.jac_work(nth),
            (np.empty(3), np.empty((3, 3)), np.empty((3, nth)), np.empty((3, 5))))


@njit(entry=True)
def jukf_full_rows(b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo,
                   st):
    """The joint UKF's kernel of the full layout and the latent input (the arguments of
    :func:`estimators.filters.joint.kernel.jukf_rows`): runs ``b0 .. b1 - 1``."""
    _rows(_ukf, _ukf_work, b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio,
          hbo, st)


@njit(entry=True)
def jekf_full_rows(b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo,
                   st):
    """The joint EKF's kernel of the full layout and the latent input."""
    _rows(_ekf, _ekf_work, b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio,
          hbo, st)


@njit(inline="always")
def _rows(step, work, b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo,
          st):
    """Runs ``b0 .. b1 - 1`` of the joint filter whose predict-and-update is ``step`` (scratch ``work(...)``)."""
    nx, nz, k, nth = sizes(g)
    oe = _extra_offset(g)
    nl = int(cst[0, oe + 1])
    n = nx + k + 2 * nl
    S = int(g[G_NS])
    nu = int(g[G_NU])
    idx = est_index(g)
    rw = row_work(sf_in, si_in, cst)
    wk = (np.empty(n), np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty(n), np.empty((n, n)),
          np.empty(nz, dtype=np.bool_), np.empty(nz), np.empty((n, n)),
          (np.empty(nz, dtype=np.bool_), condition_work(n, nz), np.empty(nz), np.empty((nz, nz))),
          (np.empty(nz), np.empty((nz, nz))))
    uw = work(S, n, nz, nth, nu)
    lw = (np.empty(nl), np.empty((nl, nl)), np.empty((n, nl)), np.empty((nl, nl)), np.empty(nl), np.empty(n),
          np.empty((n, n)), np.empty((n, nl)), np.empty(nl, dtype=np.bool_), condition_work(n, nl),
          np.empty(nl), np.empty(nl), np.empty(n), np.empty(nl), np.empty(nl))
    for b in range(b0, b1):
        _row(step, b, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo, st, wk, uw,
             lw, idx, rw, n, nl)


@njit(inline="always")
def _row(step, b, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo, st, wk, uw, lw,
         idx, rw, n, nl):
    nx, nz, k, nth = sizes(g)
    Lb = n + n * n + 2 * nl
    i0 = nx + k                           # the latent input [u (nl), du (nl)]
    W = int(g[G_W])
    mc = g[int(g[G_OFF_MC]):int(g[G_OFF_MC]) + MC_LEN]
    gamma = g[G_GAMMA]
    dt = mc[2]
    row, di, cb = load_row(b, sf_in, si_in, cst, rw)
    Q, R, thk, lo, hi = row_constants(g, cb)
    oe = _extra_offset(g)
    tyre = int(cb[oe])
    logm = cb[oe + 2:oe + 2 + k]
    ch = cb[oe + 2 + k:oe + 2 + k + nl]
    var = cb[oe + 2 + k + nl:oe + 2 + k + 2 * nl]
    Ql = cb[oe + 2 + k + 2 * nl:oe + 2 + k + 2 * nl + 4 * nl * nl].reshape((2 * nl, 2 * nl))
    all_log = True
    counted = False
    for j in range(k):
        all_log = all_log and logm[j] != 0.0
        counted = counted or (j < int(g[G_NREQ]) and logm[j] != 0.0)
    a, Pa, Pa0, Qa, a_new, Pa_new, obs, zz, Lw, cw, (ev, Lz) = wk
    yl, Sl, Cl, Ll, el, a2, P2, Kl, obsl, cwl, unow, usd, a0, un1, us1 = lw
    for i in range(n):
        a[i] = row[i]
        for j in range(n):
            Pa[i, j] = row[n + i * n + j]
    for j in range(nl):
        unow[j] = row[n + n * n + j]
        usd[j] = row[n + n * n + nl + j]
    df = row[Lb:]
    u, z = np.empty(int(g[G_NU])), np.empty(nz)
    stop, stop_code, stop_ch = T, 0, 0
    for t in range(T):
        code, chn, nmiss = step_inputs(us, zs, t, b, u, z, obs, zz)
        if code != 0:
            stop, stop_code, stop_ch = t, code, chn
            break
        on = di[DI_PON] != 0
        # _Joint._augmented_prior: frozen parameters decoupled, the process noise, the measured input first
        copy2(Pa0, Pa)
        copy1(a0, a)
        if not on:
            for i in range(n):
                if i < nx or i >= i0:
                    for j in range(k):
                        Pa0[i, nx + j] = 0.0
                        Pa0[nx + j, i] = 0.0
            for i in range(k):
                for j in range(k):
                    Pa0[nx + i, nx + j] = FROZEN_VAR if i == j else 0.0
        Qa[:, :] = 0.0
        for i in range(nx):
            for j in range(nx):
                Qa[i, j] = Q[i, j]
        for j in range(k):
            Qa[nx + j, nx + j] = df[j] if on else 0.0
        ok = True
        ll_u = 0.0
        if nl > 0:
            ok, ll_u = input_update(a0, Pa0, u, ch, var, i0, yl, Sl, Cl, Ll, el, a2, P2, Kl, obsl, cwl)
        nis, accepted = 0.0, True
        if ok:
            ok, nis, accepted = step(g, mc, tyre, idx, logm, ch, i0, u, zz, obs, a0, Pa0, Qa, R, thk, nx, k, a_new,
                                     Pa_new, cw, uw)
        logdet = 0.0
        if ok:     # the innovation's whitening (a non-PD covariance: the reference's repair)
            ok, logdet, _d = whiten(cw[2], cw[3], obs, accepted, Lz, ev)
        if ok:     # _Joint._finish: the latent input moves on, repair (here: only check), clip, frozen put back
            for j in range(nl):
                un1[j] = a_new[i0 + j]
                us1[j] = math.sqrt(max(Pa_new[i0 + j, i0 + j], 0.0))
            if nl > 0:
                latent_transition(a_new, Pa_new, Ql, i0, nl)
            symmetrize(Pa_new)
            ok = all_finite1(Pa_new.ravel()) and is_pd(Pa_new, Lw)
        if ok:
            for j in range(k):
                v = a_new[nx + j]
                a_new[nx + j] = min(max(v, lo[j]), hi[j])
            if not on:
                for j in range(k):
                    a_new[nx + j] = a[nx + j]
                for i in range(n):
                    if i < nx or i >= i0:
                        for j in range(k):
                            Pa_new[i, nx + j] = 0.0
                            Pa_new[nx + j, i] = 0.0
                for i in range(k):
                    for j in range(k):
                        Pa_new[nx + i, nx + j] = Pa[nx + i, nx + j]
            # Estimator._belief_finite: a sum is finite iff all its terms are
            tot = nis
            for i in range(nx):
                tot += a_new[i]
            for i in range(nx):
                for j in range(nx):
                    tot += Pa_new[i, j]
            for i in range(k):
                tot += a_new[nx + i]
                for j in range(k):
                    tot += Pa_new[nx + i, nx + j]
            ok = math.isfinite(tot)
        if not ok:
            stop, stop_code, stop_ch = t, ST_FALLBACK, 0
            break
        copy1(a, a_new)
        copy2(Pa, Pa_new)
        copy1(unow, un1)
        copy1(usd, us1)
        for j in range(k):
            df[j] = df[j] * gamma
        rel_max = 0.0
        if g[G_SWON] != 0.0:     # the requested log parameters (the considered ones never shrink, the offsets'
            if counted:          # stds are absolute); none of them and not all log: no switch-off
                for j in range(int(g[G_NREQ])):
                    if logm[j] != 0.0:
                        rel_max = max(rel_max, math.sqrt(Pa[nx + j, nx + j]))
            elif not all_log:
                rel_max = math.inf
        dof = nz - nmiss
        # the input's log-likelihood joins the readings' (health_step adds -logdet / 2)
        health_step(g, df, di, (pos0 + t) % W, nis, dof, accepted, nmiss, a[nx:nx + k], rel_max, dt, hfo, hio, hbo,
                    t, b, ev, logdet - 2.0 * ll_u)
        write_estimate(a[:nx], Pa[:nx, :nx], a[nx:nx + k], Pa[nx:nx + k, nx:nx + k], t, b, xo, Po, tho, thco)
    for i in range(n):
        row[i] = a[i]
        for j in range(n):
            row[n + i * n + j] = Pa[i, j]
    for j in range(nl):
        row[n + n * n + j] = unow[j]
        row[n + n * n + nl + j] = usd[j]
    store_row(b, row, di, sf_out, si_out)
    st[b, 0], st[b, 1], st[b, 2] = stop, stop_code, stop_ch
